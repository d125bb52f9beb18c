"""Drawing the figures of a results folder into ``figures/``, in processes side by side.

matplotlib's cost is per artist and per process start, so the figures are drawn in a pool of
forked processes: either one started before the results exist (``pm3rrr run`` forks it before
the solve, so each process imports matplotlib while the parent builds and solves; its processes
read the results from the folder), or one forked when asked, which inherits the results.
"""

from __future__ import annotations

import gc
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager, nullcontext
from pathlib import Path

from pm3rrr.study.output.files import atomic_write_bytes
from pm3rrr.study.output.read import MANIFEST_FILE, Results, load_results

from . import figures
from .figures import FIGURE_FORMATS, FIGURES_DIR, new_figure

#: at most this many processes draw figures at once
MAX_FIGURE_WORKERS = 4
#: relative cost of drawing each figure (about its number of axes): the costliest are handed out first,
#: so the processes finish together
FIGURE_COST = {"torques": 12, "fig7_tracking_summary": 8, "fig5_vibration_summary": 6, "observer": 6, "key_findings": 5}
_SHARED: dict[str, Results] = {}  # the results a forked worker draws from (inherited, never pickled)
_READ: dict[tuple[str, int], Results] = {}  # a drawing process's results, read once per folder and manifest


def figure_workers() -> int:
    """How many processes draw figures: the idle CPUs this process may use, counting itself as idle
    (the CPUs less the 1-minute load average, plus one; at most :data:`MAX_FIGURE_WORKERS`).  1 where
    processes cannot be forked; on a busy machine more processes would only compete for the same CPUs."""
    if "fork" not in multiprocessing.get_all_start_methods():
        return 1
    cpus = _usable_cpus()
    try:
        idle = cpus - os.getloadavg()[0] + 1.0
    except OSError:
        idle = cpus
    return max(1, min(cpus, MAX_FIGURE_WORKERS, int(round(idle))))


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _drawing_process(warm_up_lock=None) -> None:
    """Set up a process that draws: its garbage collections leave what it inherited alone (a collection
    would touch, and so copy, every memory page inherited from the parent), Ctrl-C is the parent's to
    handle, and matplotlib is imported and its font loaded before the first figure is asked for (one
    process after the other with ``warm_up_lock``: on the one CPU the parent leaves idle)."""
    gc.freeze()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with warm_up_lock or nullcontext():
        new_figure("warm-up", 1, 1, (3.0, 2.0))[0].canvas.draw()


def _render_shared(name: str, formats) -> dict[str, bytes]:
    return figures.render_figure(_SHARED["results"], name, formats)


def _render_read(directory: str, name: str, formats) -> dict[str, bytes]:
    """In a process started before the results were written: read them (once per folder and manifest), draw."""
    key = (directory, Path(directory, MANIFEST_FILE).stat().st_mtime_ns)
    if key not in _READ:
        _READ.clear()
        _READ[key] = load_results(directory, tables=("timeseries", "metrics"))
    return figures.render_figure(_READ[key], name, formats)


@contextmanager
def drawing_processes(workers: int | None = None) -> Iterator[ProcessPoolExecutor | None]:
    """Processes for :func:`write_figures` (its ``pool``), forked now so that each imports matplotlib while
    this process does other work (in `pm3rrr run`, while it builds and solves).  ``workers`` defaults to
    the usable CPUs (at most :data:`MAX_FIGURE_WORKERS`), whatever the load: they import one after the
    other on the CPU the build leaves idle, and on a busy machine more processes get a larger share of
    it.  Yields None where processes cannot be forked (the figures are then drawn here)."""
    if "fork" not in multiprocessing.get_all_start_methods():
        yield None
        return
    workers = workers or min(_usable_cpus(), MAX_FIGURE_WORKERS)
    fork = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(workers, mp_context=fork, initializer=_drawing_process, initargs=(fork.Lock(),)) as pool:
        for _ in range(workers):  # a pool may fork on demand: ask each process for something now
            pool.submit(int)
        yield pool


def _collect(futures: dict[Future, str], progress) -> dict[str, dict[str, bytes]]:
    done = {}
    for future in as_completed(futures):
        done[futures[future]] = future.result()
        if progress:
            progress(futures[future])
    return done


def _render_all(
    results: Results, formats, workers: int, progress, pool: ProcessPoolExecutor | None = None
) -> dict[str, dict[str, bytes]]:
    """Every figure's files, drawn in ``pool`` if given, else in ``workers`` processes forked now (or here
    when 1); ``progress(name)`` per figure."""
    names = sorted(figures.FIGURES, key=lambda n: -FIGURE_COST.get(n, 3))
    try:
        if pool is not None:
            directory = str(results.directory.resolve())
            return _collect({pool.submit(_render_read, directory, name, formats): name for name in names}, progress)
        if workers > 1 and len(names) > 1:
            _SHARED["results"] = results
            with ProcessPoolExecutor(
                max_workers=min(workers, len(names)),
                initializer=_drawing_process,
                mp_context=multiprocessing.get_context("fork"),
            ) as forked:
                return _collect({forked.submit(_render_shared, name, formats): name for name in names}, progress)
    except (BrokenProcessPool, OSError):
        pass  # no processes to be had: draw here
    finally:
        _SHARED.clear()
    done = {}
    for name in names:
        if progress:
            progress(name)
        done[name] = figures.render_figure(results, name, formats)
    return done


def write_figures(
    results_dir: Path | str | Results,
    svg: bool = False,
    progress: Callable[[str], None] | None = None,
    workers: int | None = None,
    pool: ProcessPoolExecutor | None = None,
) -> list[Path]:
    """Draw every figure of ``results_dir`` and save it as PNG (and SVG if ``svg``) under ``figures/``.

    The figures are drawn in ``pool`` (from :func:`drawing_processes`; its processes read the results
    from the folder) or in parallel processes forked now (``workers``, default :func:`figure_workers`);
    ``progress(name)`` is called as each figure is done.  A stale SVG of an earlier run is removed
    when no SVG is written, so the folder never mixes
    figures of two runs."""
    results = (
        results_dir if isinstance(results_dir, Results) else load_results(results_dir, tables=("timeseries", "metrics"))
    )
    out = results.directory / FIGURES_DIR
    formats = FIGURE_FORMATS if svg else ("png",)
    files = _render_all(results, formats, figure_workers() if workers is None else workers, progress, pool)
    paths = []
    for name in figures.FIGURES:
        for fmt in formats:
            paths.append(atomic_write_bytes(out / f"{name}.{fmt}", files[name][fmt]))
        if not svg:
            (out / f"{name}.svg").unlink(missing_ok=True)
    return paths
