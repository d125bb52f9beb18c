"""The variants of a study as one batch: run one after the other or side by side, or compile.

:func:`run_study` is what ``pm3rrr run`` and the fidelity study call; one variant is
:func:`~pm3rrr.study.run.engine.run_variant`, several side by side are
:func:`~pm3rrr.study.run.parallel.run_in_processes`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.definitions.study import Study
from pm3rrr.study.systems.compiler import CompileReport, compile_system, is_compiled
from pm3rrr.study.systems.system import BoundSystem

from .engine import VariantRun, run_variant
from .parallel import run_in_processes


def run_study(
    study: Study,
    variants: list[str] | None = None,
    progress: Callable[[str, str], None] | None = None,
    *,
    on_time: Callable[[str, float], None] | None = None,
    on_done: Callable[[VariantRun], None] | None = None,
    workers: int = 1,
) -> list[VariantRun]:
    """Run the named variants (default: all, each once); the runs come back in the study's order.

    ``progress(name, event)`` is called with event "start" and then "ok" or "failed";
    ``on_time(name, t)`` with the simulated time [s] reached; ``on_done(run)`` with each
    finished run (so a caller keeps the finished ones if the rest is interrupted).  With
    ``workers`` > 1 the variants run side by side in that many processes (:mod:`~pm3rrr.study.run.parallel`).
    """
    wanted = list(dict.fromkeys(variants or [c.name for c in study.controllers]))
    for name in wanted:
        study.controller(name)  # raises KeyError naming the known variants
    if workers > 1 and len(wanted) > 1:
        return run_in_processes(study, wanted, min(workers, len(wanted)), progress, on_time, on_done)
    runs = []
    for name in wanted:
        if progress:
            progress(name, "start")
        tick = (lambda t, name=name: on_time(name, t)) if on_time else None
        run = run_variant(study, study.controller(name), on_time=tick)
        runs.append(run)
        if on_done:
            on_done(run)
        if progress:
            progress(name, run.status)
    return runs


def check_state(loop: BoundSystem) -> np.ndarray:
    """A state to check a compiled loop at: its start moved off rest by a fraction of each state's
    typical size (a different fraction per state, so no term vanishes by symmetry), for any plant."""
    x0, _ = loop.initial_state()
    fractions = 0.1 * np.sin(1.0 + np.arange(loop.system.n_states))
    return x0 + fractions * loop.system.typical_sizes


def compile_study(
    study: Study, variants: list[str] | None = None, progress: Callable[[str, str], None] | None = None
) -> list[CompileReport]:
    """Compile each variant's closed-loop right-hand side into the function cache.

    Returns one :class:`~pm3rrr.study.systems.compiler.CompileReport` per variant; later runs of any
    study with the same structures evaluate the compiled code."""
    reports = []
    for name in list(dict.fromkeys(variants or [c.name for c in study.controllers])):
        spec = study.controller(name)
        if progress:
            progress(name, "start")
        loop = closed_loop_system(study, spec)
        if is_compiled(loop.system):  # the check state would build the symbolic loop for nothing
            reports.append(CompileReport(loop.system.name, 0, 0.0, already=True))
        else:
            reports.append(compile_system(loop.system, loop.values, check_state(loop)))
        if progress:
            progress(name, "ok")
    return reports
