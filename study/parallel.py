"""Variants of one study side by side in worker processes (``pm3rrr run --workers``).

On an empty cache the controllers' SX parts are first built side by side (each into the disk
cache).  The closed loops are then assembled in this process (variants share parts and the derivative
functions CasADi generates for them, so the second im-like variant costs almost nothing), then
the workers are forked and only solve; the heaviest structures (im) are handed out first.
Progress events come back through a queue, read while waiting; a finished run comes back whole (time series
included) and is handed to ``on_done`` at once, so an interruption keeps every finished run.
On Linux the workers are forked (they start in milliseconds, with the parent's imports).
"""
from __future__ import annotations

import multiprocessing
import queue
import sys
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Callable

from .controller import ControllerStructure, build_parts, missing_parts
from .engine import prepare_variant, run_variant
from .spec import Study

#: relative cost of a structure, to hand out the expensive variants first
COST = {"im": 3, "sp": 2, "bs": 1}

_events = None  # the worker's end of the progress queue


def _init(events) -> None:
    global _events
    _events = events


def _run(study: Study, name: str):
    _events.put((name, "start", None))
    return run_variant(study, study.controller(name), on_time=lambda t: _events.put((name, "time", t)))


def run_in_processes(study: Study, wanted: list[str], workers: int,
                     progress: Callable[[str, str], None] | None,
                     on_time: Callable[[str, float], None] | None,
                     on_done: Callable | None) -> list:
    """Run ``wanted`` in ``workers`` processes; see :func:`~pm3rrr.study.engine.run_study`."""
    context = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    events = context.Queue()
    done: dict[str, object] = {}

    def drain() -> None:  # progress of the runs not finished yet (a late event is dropped)
        while True:
            try:
                name, kind, value = events.get_nowait()
            except queue.Empty:
                return
            if name in done:
                continue
            if kind == "start" and progress:
                progress(name, "start")
            elif kind == "time" and on_time:
                on_time(name, value)

    order = sorted(wanted, key=lambda n: -COST.get(study.controller(n).kind, 1))
    missing = missing_parts([ControllerStructure.of(study.controller(n)) for n in order])
    if len(missing) > 1:  # an empty cache: the SX parts side by side, each into the disk cache
        with ProcessPoolExecutor(min(workers, len(missing)), mp_context=context) as pool:
            list(pool.map(build_parts, missing))
    build_s = {}  # assembled here once: the variants share parts and their derivatives, which
    for name in order:  # forked workers inherit
        build_s[name] = prepare_variant(study, study.controller(name))[1]
    others = set(multiprocessing.active_children())  # children that are not this pool's workers
    pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_init, initargs=(events,))
    try:
        pending = {pool.submit(_run, study, name): name for name in order}
        while pending:
            finished, _ = wait(pending, timeout=0.05, return_when=FIRST_COMPLETED)
            drain()
            for future in finished:
                name = pending.pop(future)
                run = future.result()
                run.build_time_s += build_s[name]
                done[name] = run
                if on_done:
                    on_done(run)
                if progress:
                    progress(name, run.status)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        for _ in range(50):  # an interrupted run must not leave workers behind
            workers_alive = set(multiprocessing.active_children()) - others
            if not workers_alive:
                break
            for process in workers_alive:
                process.terminate()
            for process in workers_alive:
                process.join(timeout=0.2)
        raise
    pool.shutdown(wait=True)
    return [done[name] for name in wanted]
