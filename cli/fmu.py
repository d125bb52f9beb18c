"""`pm3rrr fmu ...`: build the FMI 2.0 FMUs of a study and check them."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from pm3rrr.fmu.couplings import COSIM_STEPS_S, DEFAULT_COUPLINGS
from pm3rrr.fmu.platforms import PLATFORM, PLATFORMS

from .common import console, fail, study_or_exit

app = typer.Typer(
    help="Build and check FMI 2.0 FMUs (Model Exchange and Co-Simulation) of the plant, each "
    "controller and each closed loop.",
    no_args_is_help=True,
)

STUDY = typer.Argument(..., help="The study file (YAML), e.g. configs/paper.yaml.")
OUT = typer.Option(None, "--out", help="The folder of the FMUs (default: results/STUDY_NAME/fmu).")
VARIANTS = typer.Option(
    None, "--variant", help="Only this controller variant (repeatable; default: all of the study's variants)."
)
CLOSED_LOOP = typer.Option(
    True,
    "--closed-loop/--no-closed-loop",
    help="Also build one closed-loop FMU (plant and controller) per variant (bs, sp: seconds; "
    "im, im_nc: minutes and about 2.5 GB each, for the Jacobian of the whole loop).",
)


def _announce_start(name: str, event: str) -> None:
    if event == "start":
        console.print(f"building {name} ...")


def _variants_or_exit(study_file: Path, study, variants: list[str] | None) -> None:
    """Exit 2 before any work if a --variant is no controller of the study (as `pm3rrr run` does)."""
    from pm3rrr.fmu.build import unknown_variants

    bad = unknown_variants(study, variants)
    if bad:
        known = ", ".join(c.name for c in study.controllers)
        fail(f"{study_file}: --variant {bad[0]!r} is not a controller of this study. Fix: use one of {known}")


@app.command("build")
def build(
    study_file: Path = STUDY,
    out: Path = OUT,
    variants: list[str] = VARIANTS,
    opt: str = typer.Option(
        "auto",
        "--opt",
        help="The gcc optimisation of the generated model code "
        "(auto: -O2; the code is written in small functions, so -O2 stays fast).",
    ),
    closed_loop: bool = CLOSED_LOOP,
    platforms: str = typer.Option(
        PLATFORM,
        "--platforms",
        help=f"Comma-separated binaries to put in each FMU, of {', '.join(PLATFORMS)} "
        "(win64: cross-compiled with mingw-w64, x86_64-w64-mingw32-gcc).",
    ),
) -> None:
    """Generate, compile (gcc for linux64; mingw-w64 for win64) and package plant.fmu, one VARIANT.fmu per
    controller and one closedloop_VARIANT.fmu per controller.

    With the study's implementation: section VARIANT.fmu is the controller on its board and
    closedloop_VARIANT.fmu the sampled-data loop: they sample, compute and hold at the instants k T,
    T their fixed parameter board_sample_period_s (docs/fmu.md, "Sampled FMUs")."""
    from pm3rrr.fmu.build import build_study, default_out_dir
    from pm3rrr.fmu.platforms import FmuBuildError, check_toolchains, parse_platforms

    study = study_or_exit(study_file)
    _variants_or_exit(study_file, study, variants)
    try:
        wanted = parse_platforms(platforms)
        check_toolchains(wanted)
    except (ValueError, FmuBuildError) as exc:
        fail(str(exc))
    out = out or default_out_dir(study)
    try:
        built = build_study(
            study,
            out,
            variants or None,
            optimisation=opt,
            closed_loop=closed_loop,
            platforms=wanted,
            progress=_announce_start,
        )
    except (FmuBuildError, KeyError) as exc:
        fail(str(exc), code=1)
    table = Table(title=f"FMUs in {out}")
    for col in ("FMU", "GUID", "build time [s]"):
        table.add_column(col)
    for b in built:
        table.add_row(b.path.name, b.guid, f"{b.build_time_s:.1f}")
    console.print(table)


@app.command("check")
def check(
    study_file: Path = STUDY,
    out: Path = OUT,
    variants: list[str] = VARIANTS,
    steps: list[float] = typer.Option(list(COSIM_STEPS_S), "--step", help="A communication step [s] (repeatable)."),
    couplings: list[str] = typer.Option(
        list(DEFAULT_COUPLINGS),
        "--coupling",
        help="A coupling: hold, sensor_derivatives or extrapolated_torque (repeatable).",
    ),
    build_missing: bool = typer.Option(True, help="Build the FMUs that are not there yet."),
    closed_loop: bool = CLOSED_LOOP,
    other_importers: bool = typer.Option(
        True,
        "--other-importers/--no-other-importers",
        help="Also run every FMU with fmpy.simulate_fmu at default options, "
        "plant and controller in libcosim at 1e-5 s and each closed-loop FMU in "
        "fmpy CS/ME and libcosim at 1e-3 s.",
    ),
) -> None:
    """Validate the FMUs and compare the plant open loop and the co-simulation with the Python engine.

    A controller on a board (implementation:) is co-simulated once, at its sample period with every
    signal held, and must reproduce the engine's digital run within 1e-6 relative (--step and
    --coupling apply to continuous controllers).

    Writes cosim_check.parquet/.md, cosim_metrics.parquet, openloop_check.parquet and
    importer_check.parquet next to the FMUs; exits 1 if a check fails."""
    from pm3rrr.fmu.build import build_study, default_out_dir
    from pm3rrr.fmu.check import check_arguments, run_check, write_check
    from pm3rrr.fmu.platforms import FmuBuildError
    from pm3rrr.fmu.study_fmus import identifier_of

    study = study_or_exit(study_file)
    _variants_or_exit(study_file, study, variants)
    try:
        check_arguments(tuple(steps), tuple(couplings))
    except ValueError as exc:
        fail(str(exc))
    out = out or default_out_dir(study)
    names = variants or [c.name for c in study.controllers]
    wanted = ["plant"] + names + ([identifier_of(study.controller(n)) for n in names] if closed_loop else [])
    if build_missing and not all((out / f"{n}.fmu").is_file() for n in wanted):
        console.print("building the missing FMUs first ...")
        try:
            build_study(study, out, names, closed_loop=closed_loop)
        except FmuBuildError as exc:
            fail(str(exc), code=1)
    try:
        report = run_check(
            study,
            out,
            names,
            tuple(steps),
            tuple(couplings),
            progress=lambda *a: console.print("checking", *a),
            other_importers=other_importers,
            closed_loop=closed_loop,
        )
    except (FileNotFoundError, ValueError) as exc:
        fail(str(exc))
    files = write_check(report, out, study)
    console.print(report.open_loop.to_string(index=False))
    console.print(report.cosim.to_string(index=False))
    if len(report.importers):
        console.print(report.importers.to_string(index=False))
    for name, ok in report.verdicts().items():
        console.print(f"{name}: {'pass' if ok else '[bold red]FAIL[/]'}")
    console.print("wrote " + ", ".join(str(f) for f in files))
    if not report.passed():
        raise typer.Exit(1)
