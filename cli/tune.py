"""`pm3rrr tune STUDY.yaml`: tune each variant's gains with optuna on the sweep cluster, resumable."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from pm3rrr.study.definitions.limits import MAX_SWEEP_WORKERS
from pm3rrr.study.definitions.study import StudyError
from pm3rrr.study.output.outdir import OutputError

from .common import EXIT_FAILED, EXIT_INTERRUPTED, console, fail, sigterm_as_interrupt
from .compile import compile_variants
from .sweep import _print_summary, _progress, on_cluster


def tune(
    study_file: Path = typer.Argument(..., help="A study file with a `tune:` section, e.g. configs/tuned.yaml."),
    out: Path = typer.Option(None, "--out", help="The tuning's folder (default: results/STUDY_NAME)."),
    workers: int = typer.Option(None, "--workers", help="Local worker processes (default: the cores)."),
    scheduler: str = typer.Option(
        None, "--scheduler", help="Use the dask cluster at this address (e.g. tcp://host:8786) instead."
    ),
    compile_first: bool = typer.Option(
        True, "--compile/--no-compile", help="Compile the variants' closed loops to C first (as `pm3rrr sweep`)."
    ),
) -> None:
    """Tune each variant's gains (optuna TPE or CMA-ES) on the same objective and constraints.

    Every trial runs its variant on the study's plant or on the robust section's Monte Carlo plants,
    as ordinary sweep runs on dask (a row each in OUT/runs.parquet). The optuna studies live in
    OUT/tune.db, so the same command again resumes after Ctrl-C; OUT/trials.parquet holds one row per
    trial, OUT/tune.json the best gains and the runs at paper and tuned gains, OUT/tune.md the report
    with its figures (docs/tuning.md). Exit code 2 for bad input, 130 when interrupted."""
    with sigterm_as_interrupt():
        _tune(study_file, out, workers, scheduler, compile_first)


def _tune(study_file: Path, out: Path | None, workers: int | None, scheduler: str | None, compile_first: bool) -> None:
    from pm3rrr.study.report.tunereport import write_tune_report
    from pm3rrr.study.sweep.store import check_sweep_dir
    from pm3rrr.study.sweep.tune import load_tune, run_tune
    from pm3rrr.study.systems.compiler import CompileError

    if workers is not None and not 1 <= workers <= MAX_SWEEP_WORKERS:
        fail(f"--workers {workers}: use between 1 and {MAX_SWEEP_WORKERS} worker processes")
    try:
        plan = load_tune(study_file)
        out_dir = check_sweep_dir(out or Path("results") / plan.base.name, plan.base.name)
    except (StudyError, OutputError) as exc:
        fail(escape(str(exc)))
    if compile_first:
        try:
            compile_variants(plan.base, plan.variants)
        except CompileError as exc:
            console.print(f"[yellow]warning:[/] {escape(str(exc))}; the runs are interpreted")
    with _progress() as bar:
        task = bar.add_task(f"{plan.base.name}: trials", total=None, failed=0)

        def on_progress(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        outcome = on_cluster(
            run_tune,
            plan,
            out_dir,
            workers=workers,
            scheduler=scheduler,
            on_progress=on_progress,
            compile_loops=compile_first,
        )
    _print_summary(outcome)
    if outcome.interrupted:
        fail(
            f"interrupted; the finished trials are kept in {out_dir / 'tune.db'}. Fix: run the same command "
            "again to go on",
            EXIT_INTERRUPTED,
        )
    if outcome.stopped:
        fail(
            f"stopped: {escape(outcome.stopped)}; the trials are in {out_dir / 'trials.parquet'}. Fix: check the "
            "gains' ranges and the objective's metrics against a `pm3rrr run` of the study",
            EXIT_FAILED,
        )
    written = write_tune_report(out_dir)
    console.print(
        "trials: " + ", ".join(f"{v} {n} (resumed {outcome.resumed.get(v, 0)})" for v, n in outcome.trials.items())
    )
    from pm3rrr.study.report.tunereport import read_tune

    data, _ = read_tune(out_dir)
    for v, best in data["best"].items():
        if best is None:
            console.print(f"[yellow]no trial of {v} met the constraints[/]: tune.json has no tuned gains for it")
        else:
            gains = ", ".join(f"{g} = {x:.4g}" for g, x in best["gains"].items())
            console.print(f"{v}: {gains} (objective {best['objectives'][0]:.4g})", highlight=False)
    console.print(f"wrote {len(written)} report files to {out_dir}", highlight=False)
