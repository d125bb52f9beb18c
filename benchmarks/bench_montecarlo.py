"""Benchmark (not a test): a Monte Carlo sweep end to end with its report, every process counted.

    .venv/bin/python benchmarks/bench_montecarlo.py [configs/montecarlo_10k.yaml] [--samples N] [--out DIR]

Runs ``pm3rrr sweep STUDY`` and then ``pm3rrr report`` on its folder, each as a child process, and prints
for each: wall time, CPU-s of the process and of every process it started (the dask scheduler, nannies,
workers, compilers: ``os.wait4``'s rusage of the child, which holds its reaped descendants), the peak of
the resident memory summed over the whole process tree (sampled every half second with psutil), and the
load average before, during (mean of the samples) and after.  Then it reads ``runs.parquet`` with pandas,
and with duckdb and polars where they are installed, and prints the answer: per claim of the paper for
IM against BS, the fraction of the plants where IM beats BS.  ``--samples N`` cuts the sweep to N plants
(a copy of the study file with ``sweep.random.samples: N``), the way to try it before the full run.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil
import yaml

ROOT = Path(__file__).resolve().parents[1]


def _tree_rss(pid: int) -> int:
    """Resident memory of ``pid`` and all its descendants [bytes]."""
    try:
        proc = psutil.Process(pid)
        procs = [proc, *proc.children(recursive=True)]
    except psutil.NoSuchProcess:
        return 0
    total = 0
    for p in procs:
        try:
            total += p.memory_info().rss
        except psutil.NoSuchProcess:
            pass
    return total


def measured(argv: list[str]) -> dict:
    """Run ``argv``; its wall, CPU (all processes), peak tree memory and load averages."""
    load0 = os.getloadavg()
    start = time.perf_counter()
    child = subprocess.Popen(argv, cwd=ROOT)
    peak, loads, done = [0], [], threading.Event()

    def sample() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], _tree_rss(child.pid))
            loads.append(os.getloadavg()[0])
            done.wait(0.5)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    _, status, usage = os.wait4(child.pid, 0)
    done.set()
    sampler.join()
    return {
        "code": os.waitstatus_to_exitcode(status),
        "wall_s": time.perf_counter() - start,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "peak_mb": peak[0] / 2**20,
        "load_before": load0[0],
        "load_mean": sum(loads) / len(loads) if loads else float("nan"),
        "load_after": os.getloadavg()[0],
    }


def _line(label: str, m: dict) -> str:
    return (
        f"  {label:24s} {m['wall_s']:8.1f} s wall {m['cpu_s']:9.1f} CPU-s {m['peak_mb']:7.0f} MB peak (all "
        f"processes)   load {m['load_before']:.1f} before, {m['load_mean']:.1f} during, {m['load_after']:.1f} after"
        f"   exit {m['code']}"
    )


def answer(folder: Path) -> None:
    """The fraction of the plants where IM beats BS, per claim of the paper, from runs.parquet."""
    import pandas as pd

    from pm3rrr.study.output.paper import PAPER_REDUCTIONS
    from pm3rrr.study.sweep.task import metric_column, metric_columns

    runs = pd.read_parquet(folder / "runs.parquet")
    units = {(s, m, d): u for _, (s, m, d, u) in metric_columns()}
    ok = runs[runs["status"] == "ok"]
    print(f"\nruns.parquet: {len(runs)} rows, {len(ok)} ok, {ok['point'].nunique()} plants (pandas)")
    for name in ("duckdb", "polars"):
        try:
            module = __import__(name)
        except ImportError:
            print(f"  {name}: not installed here (pip install {name} to check it)")
            continue
        pattern = str(folder / "runs.parquet" / "*.parquet")
        if name == "duckdb":
            count = module.sql(f"SELECT count(*) FROM read_parquet('{pattern}', union_by_name = true)").fetchall()[0][0]
        else:
            count = module.scan_parquet(pattern).select(module.len()).collect().item()
        print(f"  {name} {module.__version__}: reads runs.parquet/*.parquet, {count} rows")
    print("\nthe fraction of the plants where IM beats BS, per claim of the paper (reduction > 0):")
    for (signal, metric, direction, better, baseline), paper_pct in PAPER_REDUCTIONS.items():
        if (better, baseline) != ("im", "bs"):
            continue
        col = metric_column(signal, metric, direction, units[(signal, metric, direction)])
        wide = ok.pivot_table(index="point", columns="variant", values=col, aggfunc="first")
        both = wide[["im", "bs"]].dropna()
        beats = (both["im"] < both["bs"]).mean()
        print(
            f"  {signal:8s} {metric:12s} {direction:11s} paper {paper_pct:+7.2f} %: IM beats BS on "
            f"{100 * beats:5.1f} % of {len(both)} plants (median reduction "
            f"{100 * ((both['bs'] - both['im']) / both['bs']).median():+.1f} %)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", default="configs/montecarlo_10k.yaml")
    ap.add_argument("--samples", type=int, help="cut the sweep to this many plants")
    ap.add_argument("--out", type=Path, help="the sweep's folder (default: a temporary one)")
    args = ap.parse_args()
    study = Path(args.study)
    tmp = Path(tempfile.mkdtemp(prefix="pm3rrr-bench-mc-"))
    if args.samples:
        data = yaml.safe_load(study.read_text())
        data["sweep"]["random"]["samples"] = args.samples
        study = tmp / study.name
        study.write_text(yaml.safe_dump(data, sort_keys=False))
    out = args.out or tmp / "out"
    pm3rrr = str(Path(sys.executable).with_name("pm3rrr"))
    print(f"bench_montecarlo: {study} ({os.cpu_count()} cores), out {out}")
    sweep = measured([pm3rrr, "sweep", str(study), "--out", str(out)])
    print(_line("pm3rrr sweep", sweep), flush=True)
    report = measured([pm3rrr, "report", str(out)])
    print(_line("pm3rrr report", report), flush=True)
    total = {
        "wall_s": sweep["wall_s"] + report["wall_s"],
        "cpu_s": sweep["cpu_s"] + report["cpu_s"],
        "peak_mb": max(sweep["peak_mb"], report["peak_mb"]),
        "load_before": sweep["load_before"],
        "load_mean": (sweep["load_mean"] + report["load_mean"]) / 2,
        "load_after": report["load_after"],
        "code": sweep["code"] or report["code"],
    }
    print(_line("end to end", total))
    answer(out)


if __name__ == "__main__":
    main()
