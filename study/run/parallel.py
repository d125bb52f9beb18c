"""Variants of one study side by side in worker processes (``pm3rrr run --workers``).

On an empty cache the controllers' sets of SX parts are first built side by side, each into the
disk cache.  The variants whose parts are there start at once: the heaviest one's closed loop is
assembled in this process, then a pool of workers is forked that inherits it, solves it and
assembles the others (variants share parts and the derivative functions CasADi generates for them,
so the second im-like variant costs almost nothing), the heaviest structures (im) first.  So bs and
sp run while im's larger set
is still being built, and im's variants follow in a second pool.  Progress events come back
through a queue, read while waiting; a finished run comes back whole (time series included) and
is handed to ``on_done`` at once, so an interruption keeps every finished run.  On Linux the
workers are forked (they start in milliseconds, with the parent's imports).
"""

from __future__ import annotations

import multiprocessing
import queue
import sys
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from pm3rrr.study.control.parts import build_parts, missing_parts, with_correction
from pm3rrr.study.control.variants import KINDS, ControllerStructure
from pm3rrr.study.definitions.study import Study

from .engine import prepare_variant, run_variant

_events = None  # the worker's end of the progress queue


def _init(events) -> None:
    global _events
    _events = events


def _run(study: Study, name: str):
    events = _events
    assert events is not None, "a worker of run_in_processes has its progress queue"
    events.put((name, "start", None))
    return run_variant(study, study.controller(name), on_time=lambda t: events.put((name, "time", t)))


def _stop_children(others: set) -> None:
    """Terminate (then kill) every child process not in ``others`` and reap it."""
    for attempt in range(50):
        alive = set(multiprocessing.active_children()) - others
        if not alive:
            return
        for process in alive:
            process.terminate() if attempt < 5 else process.kill()
        for process in alive:
            process.join(timeout=0.2)


def run_in_processes(
    study: Study,
    wanted: list[str],
    workers: int,
    progress: Callable[[str, str], None] | None,
    on_time: Callable[[str, float], None] | None,
    on_done: Callable | None,
) -> list:
    """Run ``wanted`` in ``workers`` processes; see :func:`~pm3rrr.study.run.batch.run_study`."""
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

    order = sorted(wanted, key=lambda n: -KINDS[study.controller(n).kind].cost)
    structures = {name: ControllerStructure.of(study.controller(name)) for name in order}
    missing = missing_parts(structures.values())
    others = set(multiprocessing.active_children())  # children that are not ours
    builders = None
    building: dict = {}  # future -> the part set it builds
    if len(missing) > 1 or (missing and len({with_correction(s) for s in structures.values()}) > 1):
        builders = ProcessPoolExecutor(min(workers, len(missing)), mp_context=context)
        building = {builders.submit(build_parts, s): with_correction(s) for s in missing}
    pools: list[ProcessPoolExecutor] = []
    pending: dict = {}  # future -> variant
    build_s: dict[str, float] = {}
    waiting = list(order)

    def launch(names: list[str]) -> None:
        # the heaviest is assembled here, then workers are forked that inherit it: its siblings share
        # its parts and derivative functions, so each worker assembles the others in a fraction of the
        # time, side by side instead of one after the other here
        build_s[names[0]] = prepare_variant(study, study.controller(names[0]))[1]
        # the cores a builder still holds are not the pool's: im's build is the longest path
        size = max(1, min(workers - len(building), len(names)))
        pool = ProcessPoolExecutor(size, mp_context=context, initializer=_init, initargs=(events,))
        pools.append(pool)
        pending.update({pool.submit(_run, study, name): name for name in names})

    try:
        while waiting or pending or building:
            ready = [n for n in waiting if with_correction(structures[n]) not in building.values()]
            if ready:
                launch(ready)
                waiting = [n for n in waiting if n not in ready]
            finished, _ = wait([*pending, *building], timeout=0.05, return_when=FIRST_COMPLETED)
            drain()
            for future in finished:
                if future in building:
                    future.result()
                    del building[future]
                    continue
                name = pending.pop(future)
                run = future.result()
                run.build_time_s += build_s.get(name, 0.0)
                done[name] = run
                if on_done:
                    on_done(run)
                if progress:
                    progress(name, run.status)
    except BaseException:  # an interrupted run must not leave workers behind
        executors = [*pools, *([builders] if builders else [])]
        for pool in executors:
            pool.shutdown(wait=False, cancel_futures=True)
        _stop_children(others)
        for pool in executors:  # the pools' manager threads may replace a worker that died: join
            pool.shutdown(wait=True)  # them, then stop what they started
        _stop_children(others)
        raise
    for pool in [*pools, *([builders] if builders else [])]:
        pool.shutdown(wait=True)
    return [done[name] for name in wanted]
