"""The variants of a study as one batch: run one after the other or side by side, or compile.

:func:`run_study` is what ``pm3rrr run`` and the fidelity study call; one variant is
:func:`~pm3rrr.study.run.engine.run_variant`, several side by side are
:func:`~pm3rrr.study.run.parallel.run_in_processes`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.definitions.study import Study
from pm3rrr.study.systems.compiler import CompileError, CompileReport, compile_system, compiler_available, is_compiled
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
    study: Study, variants: list[str] | None = None, on_compile: Callable[[str], None] | None = None
) -> list[CompileReport]:
    """Compile each variant's closed-loop right-hand side into the function cache.

    Returns one :class:`~pm3rrr.study.systems.compiler.CompileReport` per variant (``already`` for a
    loop the cache holds, or that an earlier variant of the list shares); ``on_compile(loop)`` is
    called before a loop is compiled.  Later runs of any study with the same structures evaluate the
    compiled code."""
    reports = []
    for name in list(dict.fromkeys(variants or [c.name for c in study.controllers])):
        loop = closed_loop_system(study, study.controller(name))
        if is_compiled(loop.system):  # the check state would build the symbolic loop for nothing
            reports.append(CompileReport(loop.system.name, 0, 0.0, already=True))
            continue
        if not compiler_available():
            raise CompileError(f"no C compiler (gcc) on PATH to compile {loop.system.name}")
        if on_compile:
            on_compile(loop.system.name)
        reports.append(compile_system(loop.system, loop.values, check_state(loop)))
    return reports


@dataclass
class CompileOutcome:
    """What step 1 did: the loops compiled now, those found compiled, and why any run interpreted."""

    compiled: list[str] = field(default_factory=list)  # loops compiled now (their first use)
    present: list[str] = field(default_factory=list)  # loops the cache held compiled already
    seconds: float = 0.0  # wall time of compiling [s]
    cpu_s: float = 0.0  # CPU of this process and the compilers it ran [s]
    interpreted: str = ""  # why the loops run interpreted ("" when they do not)

    def summary(self) -> str:
        """One line saying what happened (for the run's output)."""
        if self.interpreted:
            return f"the closed loops run interpreted: {self.interpreted}"
        if self.compiled:
            return (
                f"compiled {', '.join(self.compiled)} (their first use: {self.seconds:.1f} s, {self.cpu_s:.1f} CPU-s, "
                "gcc -O1, into the function cache); later runs of these loops start compiled"
            )
        return f"compiled loops from the function cache: {', '.join(self.present)}"


def _cpu_s() -> float:
    """CPU [s] of this process and of the children it waited for (the compilers)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def compile_loops(study: Study, variants: list[str], compiling: Callable[[str], None] | None = None) -> CompileOutcome:
    """Compile the closed loops of ``variants`` the function cache lacks (each loop once: im and im_nc
    share one).  Without gcc, or when compiling fails, the loops run interpreted and the outcome says
    why; a study on a board (``implementation:``) cannot run interpreted, so there a failure raises
    :class:`~pm3rrr.study.systems.compiler.CompileError`."""
    outcome = CompileOutcome()
    start, cpu = time.perf_counter(), _cpu_s()
    try:
        reports = compile_study(study, variants, on_compile=compiling)
    except CompileError as exc:
        if study.implementation is not None:
            raise
        outcome.interpreted = (
            f"compiling failed ({exc})"
            if compiler_available()
            else "no C compiler (gcc) on PATH to compile them (same results within 1e-5, slower); install gcc"
        )
        return outcome
    for r in reports:
        target = outcome.present if r.already else outcome.compiled
        if r.system not in outcome.present + outcome.compiled:
            target.append(r.system)
    outcome.seconds, outcome.cpu_s = time.perf_counter() - start, _cpu_s() - cpu
    return outcome
