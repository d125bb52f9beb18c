"""Benchmark (not a test): time the figures and the report of a results folder.

    .venv/bin/python benchmarks/bench_report.py [results/paper] [--repeat N]

Prints the machine and its load (nproc, uptime), the import time of matplotlib and of the report
module, then per figure the time to draw it and to encode it as PNG and as SVG (one process),
the time to render and embed the report, and end to end (figures + report.md + report.html):

* ``default``: PNG only, drawn in as many processes as there are idle CPUs (what `pm3rrr run` and
  `pm3rrr report` do)
* ``one process``: PNG only, drawn here
* ``baseline --svg``: PNG and SVG, drawn here (the way before: every figure also as SVG)
* ``started before``: PNG, drawn by processes started (and warm: matplotlib imported) before, as
  `pm3rrr run` starts them before it solves

Each end-to-end figure is the best of N runs on a copy of the folder (the original is not touched),
as wall time and as CPU time (this process and the drawing processes): on a loaded machine the
CPU time is the steadier number.
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_t0 = time.perf_counter()
import matplotlib  # noqa: E402

_t_matplotlib = time.perf_counter() - _t0
from pm3rrr.study.output.read import load_results  # noqa: E402
from pm3rrr.study.report import (  # noqa: E402
    drawing,
    figures,
    report,
)

_t_report_module = time.perf_counter() - _t0 - _t_matplotlib


def machine() -> str:
    cpu = (
        next(
            (
                line.split(":", 1)[1].strip()
                for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")
            ),
            platform.processor(),
        )
        if Path("/proc/cpuinfo").exists()
        else ""
    )
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    return (
        f"nproc {os.cpu_count()} ({cpu}); uptime: {uptime}; Python {platform.python_version()}, "
        f"matplotlib {matplotlib.__version__}"
    )


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (the drawing processes)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def best(n: int, fun) -> tuple[float, float]:
    """(wall, CPU) seconds of the fastest of ``n`` calls."""
    runs = []
    for _ in range(n):
        start, cpu = time.perf_counter(), _cpu_s()
        fun()
        runs.append((time.perf_counter() - start, _cpu_s() - cpu))
    return min(runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="?", default="results/paper")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    if not Path(args.results, "manifest.json").is_file():
        sys.exit(f"{args.results}: no results folder; run `pm3rrr run configs/paper.yaml` first")
    print(f"machine: {machine()}")
    print(
        f"imports: matplotlib {_t_matplotlib:.2f} s, pm3rrr.study.report.report (pandas, casadi, ...) "
        f"{_t_report_module:.2f} s (once per process; not in the figures below)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "results"
        shutil.copytree(args.results, folder, ignore=shutil.ignore_patterns("*.mcap", "fmu", "figures"))
        start = time.perf_counter()
        results = load_results(folder)
        print(f"load the results folder: {time.perf_counter() - start:.3f} s")
        print(f"{'figure':28s} {'draw [s]':>9s} {'PNG [s]':>8s} {'SVG [s]':>8s} {'PNG [kB]':>9s}")
        totals = [0.0, 0.0, 0.0]
        for name, build in figures.FIGURES.items():
            start = time.perf_counter()
            fig = build(results)
            drawn = time.perf_counter()
            png = io.BytesIO()
            fig.savefig(png, format="png", dpi=figures.PNG_DPI)
            encoded = time.perf_counter()
            fig.savefig(io.BytesIO(), format="svg")
            svg = time.perf_counter()
            row = [drawn - start, encoded - drawn, svg - encoded]
            totals = [a + b for a, b in zip(totals, row)]
            print(f"{name:28s} {row[0]:9.3f} {row[1]:8.3f} {row[2]:8.3f} {len(png.getvalue()) / 1024:9.0f}")
        print(f"{'all (one process)':28s} {totals[0]:9.3f} {totals[1]:8.3f} {totals[2]:8.3f}")
        pngs = {p.stem: p for p in drawing.write_figures(results, workers=1)}
        tables = report.report_tables(results)
        start = time.perf_counter()
        blocks = report.report_blocks(results, tables, list(pngs))
        report.render_markdown(results, blocks, pngs)
        page = report.render_html(results, blocks, pngs)
        print(
            f"report tables, text, HTML with base64 figures: {time.perf_counter() - start:.3f} s "
            f"({len(page) / 1e6:.2f} MB)"
        )
        print(
            f"\nfigures + report.md + report.html, best of {args.repeat} (the default draws in "
            f"{drawing.figure_workers()} process(es) at this load):"
        )
        for label, kwargs in (
            ("default (PNG, idle CPUs)", {}),
            ("one process (PNG)", {"workers": 1}),
            ("baseline --svg (PNG + SVG, one process)", {"svg": True, "workers": 1}),
        ):
            wall, cpu = best(args.repeat, lambda kwargs=kwargs: report.write_report(folder, **kwargs))
            print(f"  {label:42s} {wall:5.2f} s wall, {cpu:5.2f} s CPU")
        n = min(os.cpu_count() or 1, drawing.MAX_FIGURE_WORKERS)
        with drawing.drawing_processes(n) as pool:  # as `pm3rrr run`: started (and warm) before the results exist
            if pool:
                for done in [pool.submit(int) for _ in range(n)]:
                    done.result()  # each process has imported matplotlib
            wall, cpu = best(args.repeat, lambda: report.write_report(folder, pool=pool))
            label = f"started before, as pm3rrr run ({n if pool else 1} processes)"
        print(
            f"  {label:42s} {wall:5.2f} s wall, {cpu:5.2f} s CPU (this process only: the drawing processes still run)"
        )
    print(f"load afterwards: {os.getloadavg()[0]:.2f} (1 min)")


if __name__ == "__main__":
    main()
