"""Drawing the figures of a results folder into ``figures/``: in one process that imports matplotlib, and in
helpers it forks only once matplotlib is warm.

A process that draws pays about 0.6 CPU-s before its first figure (the import of matplotlib, its font, a
first draw) and the ten figures cost about as much again together, so drawing processes that each import
matplotlib cost more than they save.  One process imports it and reads the results; it then forks a helper
per further idle CPU (:func:`figure_workers`), which inherits matplotlib and the results and costs its fork,
and draws its own share of the figures beside them.

* ``pm3rrr run`` starts that one process before the build (:func:`drawing_processes`): it imports matplotlib
  while the run builds and solves, on the CPU the build leaves idle, and reads the results from the folder
  once they are written.  The command's own process never imports matplotlib.
* ``pm3rrr report`` and ``pm3rrr plot`` draw in their own process, with its forked helpers.
"""

from __future__ import annotations

import gc
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from pathlib import Path

from pm3rrr.study.output.files import atomic_write_bytes
from pm3rrr.study.output.read import MANIFEST_FILE, Results, load_results

from . import figures
from .figures import FIGURE_FORMATS, FIGURES_DIR
from .figurestyle import new_figure

#: at most this many processes draw figures at once (the drawing one and its helpers)
MAX_FIGURE_WORKERS = 4
#: relative cost of drawing each figure (about its axes and texts; others 2): the figures are shared out by it,
#: so the processes finish together
FIGURE_COST = {"torques": 6, "key_findings": 4, "fig7_tracking_summary": 4, "fig5_vibration_summary": 3, "observer": 3}
_SHARED: dict[str, Results] = {}  # the results a forked helper draws from (inherited, never pickled)
_READ: dict[tuple[str, int], Results] = {}  # a drawing process's results, read once per folder and manifest
_WARM: list[bool] = []  # matplotlib imported and its font loaded in this process


def figure_workers() -> int:
    """How many processes draw figures: the CPUs this process may use that are idle now, counting its own
    (:func:`_busy_cpus`; at most :data:`MAX_FIGURE_WORKERS`).  1 where processes cannot be forked; on a busy
    machine more processes would only compete for the same CPUs."""
    if "fork" not in multiprocessing.get_all_start_methods():
        return 1
    cpus = usable_cpus()
    return max(1, min(cpus, MAX_FIGURE_WORKERS, int(round(cpus - _busy_cpus()))))


def _busy_cpus() -> float:
    """The CPUs busy with other work now: the runnable threads but this one (``/proc/loadavg``), else the
    1-minute load average less one.  The average lags by a minute: after `pm3rrr run` has solved on every
    core it counts the run's own solve, and the figures are drawn when it is done."""
    try:
        return max(0.0, float(Path("/proc/loadavg").read_text().split()[3].split("/")[0]) - 1.0)
    except (OSError, ValueError, IndexError):
        pass
    try:
        return max(0.0, os.getloadavg()[0] - 1.0)
    except OSError:
        return 0.0


def usable_cpus() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _warm_up() -> None:
    """Import matplotlib and load its font in this process (once): what a forked helper then inherits."""
    if not _WARM:
        new_figure("warm-up", 1, 1, (3.0, 2.0))[0].canvas.draw()
        _WARM.append(True)


def _drawing_process() -> None:
    """Set up a process that draws: its garbage collections leave what it inherited alone (a collection
    would touch, and so copy, every memory page inherited from its parent), Ctrl-C is the parent's to
    handle, and matplotlib is imported and its font loaded before the first figure is asked for."""
    gc.freeze()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _warm_up()


def _helper() -> None:
    """Set up a helper forked from a drawing process: matplotlib is inherited warm."""
    gc.freeze()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _shares(names: list[str], processes: int) -> list[list[str]]:
    """``names`` in at most ``processes`` shares of about equal cost (:data:`FIGURE_COST`), costliest first;
    the first share is the drawing process's own."""
    shares: list[list[str]] = [[] for _ in range(max(1, min(processes, len(names))))]
    load = [0] * len(shares)
    for name in sorted(names, key=lambda n: -FIGURE_COST.get(n, 2)):
        k = load.index(min(load))
        shares[k].append(name)
        load[k] += FIGURE_COST.get(name, 2)
    return shares


def _render_shared(names: list[str], formats) -> dict[str, dict[str, bytes]]:
    return {name: figures.render_figure(_SHARED["results"], name, formats) for name in names}


def _draw(results: Results, names: list[str], formats, processes: int, progress=None) -> dict[str, dict[str, bytes]]:
    """Every figure of ``names`` as its files: drawn here (matplotlib imported first) and, for ``processes``
    > 1, in helpers forked once it is warm, which inherit the results; ``progress(name)`` per figure."""
    _warm_up()
    shares = _shares(names, processes if "fork" in multiprocessing.get_all_start_methods() else 1)
    done: dict[str, dict[str, bytes]] = {}

    def here(share: list[str]) -> None:
        for name in share:
            if name not in done:
                done[name] = figures.render_figure(results, name, formats)
                if progress:
                    progress(name)

    if len(shares) > 1:
        _SHARED["results"] = results
        fork = multiprocessing.get_context("fork")
        try:
            with ProcessPoolExecutor(len(shares) - 1, mp_context=fork, initializer=_helper) as helpers:
                futures = [helpers.submit(_render_shared, share, formats) for share in shares[1:]]
                here(shares[0])
                for future in as_completed(futures):
                    for name, files in future.result().items():
                        done[name] = files
                        if progress:
                            progress(name)
        except (BrokenProcessPool, OSError):
            pass  # no helpers to be had: the rest is drawn here
        finally:
            _SHARED.clear()
    for share in shares:
        here(share)
    return done


def _render_read(directory: str, names: list[str], formats, processes: int | None) -> dict[str, dict[str, bytes]]:
    """In a process started before the results were written: read them (once per folder and manifest), draw."""
    key = (directory, Path(directory, MANIFEST_FILE).stat().st_mtime_ns)
    if key not in _READ:
        _READ.clear()
        _READ[key] = load_results(directory, tables=("timeseries", "metrics"))
    return _draw(_READ[key], names, formats, figure_workers() if processes is None else processes)


@contextmanager
def drawing_processes() -> Iterator[ProcessPoolExecutor | None]:
    """The drawing process for :func:`write_figures` (its ``pool``), forked now so that it imports matplotlib
    while this process does other work (in `pm3rrr run`, while it builds and solves); when asked to draw, it
    forks its helpers.  Yields None where processes cannot be forked (the figures are then drawn here)."""
    if "fork" not in multiprocessing.get_all_start_methods():
        yield None
        return
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork"), initializer=_drawing_process) as pool:
        pool.submit(int)  # a pool may fork on demand: ask for something now
        yield pool


def write_figures(
    results_dir: Path | str | Results,
    svg: bool = False,
    progress: Callable[[str], None] | None = None,
    workers: int | None = None,
    pool: ProcessPoolExecutor | None = None,
) -> list[Path]:
    """Draw every figure of ``results_dir`` and save it as PNG (and SVG if ``svg``) under ``figures/``.

    The figures are drawn in ``pool`` (from :func:`drawing_processes`; it reads the results from the folder)
    or here, each with helpers forked once matplotlib is imported (``workers`` processes in all, default
    :func:`figure_workers`); ``progress(name)`` is called as each figure is done.  A stale SVG of an earlier
    run is removed when no SVG is written, so the folder never mixes figures of two runs."""
    results = (
        results_dir if isinstance(results_dir, Results) else load_results(results_dir, tables=("timeseries", "metrics"))
    )
    out = results.directory / FIGURES_DIR
    formats = FIGURE_FORMATS if svg else ("png",)
    names = figures.figure_names(results)
    files = None
    if pool is not None:
        try:
            files = pool.submit(_render_read, str(results.directory.resolve()), names, formats, workers).result()
        except (BrokenProcessPool, OSError):
            pass  # the drawing process is gone: draw here
        if files is not None and progress:
            for name in names:
                progress(name)
    if files is None:
        files = _draw(results, names, formats, figure_workers() if workers is None else workers, progress)
    paths = []
    for name in names:
        for fmt in formats:
            paths.append(atomic_write_bytes(out / f"{name}.{fmt}", files[name][fmt]))
        if not svg:
            (out / f"{name}.svg").unlink(missing_ok=True)
    return paths
