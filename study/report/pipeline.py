"""The run's path, top to bottom: what `pm3rrr run` does, and `pm3rrr fidelity` per plant.

:func:`run_study_folder` takes a typed study and a folder, and in this order

1. compiles the variants' closed loops the function cache does not hold yet
   (:func:`~pm3rrr.study.run.batch.compile_loops`: on
   first use, so the second run of a study is the compiled one without the user knowing about
   ``pm3rrr compile``; without gcc the loops run interpreted, and the outcome says why);
2. runs the variants and writes their results (:func:`~pm3rrr.study.output.execution.run_and_write`): in
   this process when every loop is compiled (a compiled run costs less than a process to run it in),
   side by side in forked processes when some are interpreted;
3. draws the figures and writes report.md and report.html (:func:`~.report.write_report`), in a drawing
   process forked before the build so that matplotlib is imported while the variants run.

Each step reports through :class:`RunEvents`; the command line turns them into progress bars and lines.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

from pm3rrr.study.definitions.study import Study
from pm3rrr.study.output.execution import RunOutcome, run_and_write, study_order
from pm3rrr.study.output.outdir import check_output_dir
from pm3rrr.study.run.batch import CompileOutcome, compile_loops

from .drawing import drawing_processes
from .report import write_report


@dataclass
class RunEvents:
    """What a run reports as it goes (each optional): ``compiling(loop)`` before a loop is compiled,
    ``progress(variant, event)`` ("start", then "ok" or "failed"), ``on_time(variant, t)`` with the
    simulated time [s] reached, ``report(step)`` as the figures and the report are written."""

    compiling: Callable[[str], None] | None = None
    progress: Callable[[str, str], None] | None = None
    on_time: Callable[[str, float], None] | None = None
    report: Callable[[str], None] | None = None


@dataclass
class StudyRunOutcome:
    """What :func:`run_study_folder` did: the compile step, the runs and files, the report's files."""

    compile: CompileOutcome
    run: RunOutcome
    report: list[Path] = field(default_factory=list)
    seconds: float = 0.0  # wall time of the whole run [s]


def run_study_folder(
    study: Study,
    out_dir: Path | str,
    study_file: Path | str = "",
    variants: list[str] | None = None,
    *,
    report: bool = True,
    compile: bool = True,
    workers: int | None = None,
    events: RunEvents | None = None,
) -> StudyRunOutcome:
    """Run ``variants`` (default: all) of ``study`` into ``out_dir`` (checked before anything runs), as
    the module docstring says; ``compile`` False: run what the cache holds compiled, the rest
    interpreted; ``workers``: processes for interpreted variants (default: the cores, at most the
    variants).  Raises :class:`~pm3rrr.study.output.outdir.OutputError` for a folder it may not write."""
    events = events or RunEvents()
    started = time.perf_counter()
    wanted = study_order(study, variants or [c.name for c in study.controllers])
    out_dir = check_output_dir(out_dir, wanted)
    with drawing_processes() if report else nullcontext() as figure_pool:  # it imports matplotlib meanwhile
        compiled = compile_loops(study, wanted, events.compiling) if compile else CompileOutcome()
        if not compile:
            compiled.interpreted = "not compiled (--no-compile): the loops the cache holds compiled run compiled"
        every_loop_compiled = not compiled.interpreted
        processes = 1 if every_loop_compiled else (workers or min(os.cpu_count() or 1, len(wanted)))
        outcome = run_and_write(
            study,
            wanted,
            Path(out_dir),
            study_file,
            progress=events.progress,
            on_time=events.on_time,
            workers=processes,
        )
        written: list[Path] = []
        if outcome.written and report and not outcome.interrupted:
            written = write_report(outcome.written, progress=events.report, pool=figure_pool)
    return StudyRunOutcome(compiled, outcome, written, time.perf_counter() - started)
