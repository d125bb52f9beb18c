"""Benchmark (not a test): the CPU and wall time of the figures and the report, every process counted.

    .venv/bin/python benchmarks/bench_report.py [results/paper] [--repeat N] [--run configs/paper.yaml]

Prints the machine and its load average, then

* per figure, drawn and encoded as PNG in this process (matplotlib warm): CPU-s (best of N) and its
  artists (axes, ticks, texts);
* the report (figures + report.md + report.html) of a copy of the folder, each way in a fresh process,
  as CPU-s of that process and every process it starts (``os.wait4``) beside its wall time, best of N:
  the process's start and imports alone (no report), drawn in one process, in one process and a helper
  it forks, in a process started before (as `pm3rrr run` does) with and without its helper, and the
  baseline: the pool `pm3rrr run` used before, whose processes each import matplotlib and draw a
  figure at a time (one per CPU, at most 4; today's figures, so the row shows what the layout of the
  processes costs);
* with ``--run STUDY``: `pm3rrr run STUDY` end to end (warm cache; run `pm3rrr compile STUDY` first for
  the compiled loops) with ``--no-report`` (the baseline) and with the report, all processes.

On a loaded machine the CPU-s are the steadier number; the load average is printed before each row.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

#: what a fresh process runs before each way of drawing: imports and the copy of the results folder
_PRELUDE = """
import sys
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pm3rrr.study.report import drawing, report
folder = sys.argv[1]
"""
WAYS = {
    "start + imports only (no report)": "",
    "one process": "report.write_report(folder, workers=1)",
    "one process + 1 forked helper": "report.write_report(folder, workers=2)",
    "started before, as pm3rrr run (1 process)": """
        with drawing.drawing_processes() as pool:
            pool.submit(int).result()  # matplotlib imported: as after the solve
            report.write_report(folder, pool=pool, workers=1)
    """,
    "started before + 1 forked helper": """
        with drawing.drawing_processes() as pool:
            pool.submit(int).result()
            report.write_report(folder, pool=pool, workers=2)
    """,
    "baseline: pool started before, each imports": """
        from pm3rrr.study.output.read import Results, load_results
        from pm3rrr.study.report import figures
        from pm3rrr.study.report.drawing import FIGURE_COST, MAX_FIGURE_WORKERS, _drawing_process, usable_cpus
        READ = {}

        def render(directory, name):
            if not READ:
                READ[0] = load_results(directory, tables=("timeseries", "metrics"))
            return figures.render_figure(READ[0], name)

        n = min(usable_cpus(), MAX_FIGURE_WORKERS)
        fork = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(n, mp_context=fork, initializer=_drawing_process) as pool:
            for done in [pool.submit(int) for _ in range(n)]:
                done.result()
            names = sorted(figures.FIGURES, key=lambda k: -FIGURE_COST.get(k, 2))
            files = {name: pool.submit(render, folder, name) for name in names}

            class Drawn:  # stands in for the drawing process: hands write_report the files drawn above
                def submit(self, fn, *args):
                    from concurrent.futures import Future

                    future = Future()
                    future.set_result({name: f.result() for name, f in files.items()})
                    return future

            report.write_report(folder, pool=Drawn())
    """,
}


def machine() -> str:
    info = Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []
    cpu = next((line.split(":", 1)[1].strip() for line in info if line.startswith("model name")), "")
    import matplotlib

    from pm3rrr.study.report.drawing import usable_cpus

    return (
        f"{os.cpu_count()} CPUs ({cpu or platform.processor()}), {usable_cpus()} usable; Python "
        f"{platform.python_version()}, matplotlib {matplotlib.__version__}"
    )


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load {one:.2f} {five:.2f} {fifteen:.2f}"


def in_processes(argv: list[str]) -> tuple[float, float]:
    """(wall, CPU) seconds of ``argv`` run as a child process: CPU of the child and of every process it
    started and waited for (the rusage ``wait4`` returns)."""
    start = time.perf_counter()
    child = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    assert child.stderr is not None
    errors = child.stderr.read()
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - start
    if child.returncode != 0:
        sys.exit(f"{' '.join(argv)} failed ({child.returncode}):\n{errors.decode(errors='replace')[-3000:]}")
    return wall, usage.ru_utime + usage.ru_stime


def best(n: int, argv: list[str]) -> tuple[float, float]:
    """(wall, CPU) of the run with the least CPU of ``n``."""
    return min((in_processes(argv) for _ in range(n)), key=lambda run: run[1])


def per_figure(folder: Path, repeat: int) -> None:
    import matplotlib.text

    from pm3rrr.study.output.read import load_results
    from pm3rrr.study.report import figures

    results = load_results(folder, tables=("timeseries", "metrics"))
    figures.render_figure(results, "platform_path")  # matplotlib imported, its font loaded
    print(f"\n{'figure (this process, PNG)':30s} {'CPU-s':>6s} {'axes':>5s} {'ticks':>6s} {'texts':>6s}")
    totals = [0.0, 0, 0, 0]
    for name, build in figures.FIGURES.items():
        cpu = []
        for _ in range(repeat):
            start = time.process_time()
            figures.render_figure(results, name)
            cpu.append(time.process_time() - start)
        fig = build(results)
        fig.canvas.draw()
        ticks = sum(len(a.majorTicks) + len(a.minorTicks) for ax in fig.axes for a in (ax.xaxis, ax.yaxis))
        texts = sum(1 for t in fig.findobj(matplotlib.text.Text) if t.get_visible() and t.get_text())
        row = [min(cpu), len(fig.axes), ticks, texts]
        totals = [a + b for a, b in zip(totals, row)]
        print(f"{name:30s} {row[0]:6.3f} {row[1]:5d} {row[2]:6d} {row[3]:6d}")
    print(f"{'all ten':30s} {totals[0]:6.3f} {totals[1]:5d} {totals[2]:6d} {totals[3]:6d}   ({load()})")


def ways(folder: Path, repeat: int) -> None:
    print(f"\nthe report (figures, report.md, report.html) in a fresh process, all its processes, best of {repeat}:")
    for label, body in WAYS.items():
        script = _PRELUDE + textwrap.dedent(body)
        before = load()
        wall, cpu = best(repeat, [sys.executable, "-c", script, str(folder)])
        print(f"  {label:44s} {cpu:5.2f} CPU-s {wall:5.2f} s wall   ({before})")


def end_to_end(study: str, repeat: int) -> None:
    pm3rrr = str(Path(sys.executable).with_name("pm3rrr"))
    print(f"\npm3rrr run {study} end to end, all processes, best of {repeat} (warm cache):")
    with tempfile.TemporaryDirectory() as tmp:
        for label, extra in (("--no-report (baseline)", ["--no-report"]), ("with the report", [])):
            before = load()
            wall, cpu = best(repeat, [pm3rrr, "run", study, "--out", str(Path(tmp) / "out"), *extra])
            print(f"  {label:44s} {cpu:5.2f} CPU-s {wall:5.2f} s wall   ({before})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="?", default="results/paper")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--run", metavar="STUDY", help="also time `pm3rrr run STUDY` end to end")
    args = parser.parse_args()
    if not Path(args.results, "manifest.json").is_file():
        sys.exit(f"{args.results}: no results folder; run `pm3rrr run configs/paper.yaml` first")
    print(f"machine: {machine()}; {load()}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "results"
        shutil.copytree(args.results, folder, ignore=shutil.ignore_patterns("*.mcap", "fmu", "figures"))
        per_figure(folder, args.repeat)
        ways(folder, args.repeat)
    if args.run:
        end_to_end(args.run, args.repeat)
    print(f"\n{load()} afterwards")


if __name__ == "__main__":
    main()
