"""Benchmark (not a test): `pm3rrr run` and `pm3rrr compile` now against a baseline, in one run.

    .venv/bin/python benchmarks/bench_run.py [configs/paper.yaml] [--baseline REF] [--repeat N]

The baseline is the code of the git revision REF (default ``main``), taken out with ``git archive`` into a
temporary folder and imported in its place (``PYTHONPATH``), with a function cache of its own; the same
interpreter, packages and machine, measured in the same run.  Every figure is the median of N (default
3) and counts every process a command starts (``os.wait4``'s rusage of the child holds its reaped
children: the drawing process, the workers, gcc), beside its wall time and the load average.  Printed:

* ``commands``: ``pm3rrr compile`` into an empty cache; a warm ``pm3rrr run`` with the report and with
  ``--no-report``;
* ``first use``: what a fresh machine's user pays, the README's main command twice on an empty cache:
  compile on first use (the run compiles, then runs compiled) against interpreted now and compiled for
  next time (``run --no-compile``, then ``pm3rrr compile``), each followed by the second run;
* ``phases``: a warm run of every variant split into its phases, each in a fresh process of its own
  code (the interpreter's start and the imports, loading the study, the loops' build or load, the solve,
  the sampling, metrics and parquet, the MCAP logs, the figures one by one, the report's text).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PM3RRR = str(Path(sys.executable).with_name("pm3rrr"))

#: a warm run's phases, timed in one fresh process (CPU of that process, so the forks of the command
#: are left out: the commands above count them); printed as "phase CPU-s" lines
PHASES = r"""
import sys, time, tempfile, json
from pathlib import Path
t0 = time.process_time()
def lap(name, start=[t0]):
    now = time.process_time(); print(f"PHASE {name} {now - start[0]:.4f}", flush=True); start[0] = now
import numpy, pandas, casadi
from pm3rrr.study.definitions.study import load_study
from pm3rrr.study.run import engine
from pm3rrr.study.output import write
lap("imports")
study = load_study(sys.argv[1])
lap("load the study")
loops = [engine.prepare_variant(study, c) for c in study.controllers]
lap("loops: build or load")
times = study.output_times()
trajs = [engine.solve_loop(study, loop, times, engine.integrator_of(study.simulation.method, loop.compiled))
         for loop, _ in loops]
lap("solve")
kin = engine.Kinematics(study.plant.derived(), condition_limit=study.condition_limit)
frames = [engine.sample_timeseries(loop, kin, c, t.t, t.x) for (loop, _), c, t in zip(loops, study.controllers, trajs)]
lap("sampling")
out = Path(tempfile.mkdtemp())
ts = pandas.concat(frames, ignore_index=True)
metrics = write.study_metrics(ts, study)
comparisons = write.compare(metrics, [(c.better, c.baseline) for c in study.comparisons])
write.write_parquet(ts, out / "timeseries.parquet", "t", units=True)
write.write_parquet(metrics, out / "metrics.parquet", "m")
write.write_parquet(comparisons, out / "comparisons.parquet", "c")
write.write_parquet(write.paper_comparison(metrics), out / "paper_comparison.parquet", "p")
lap("metrics and parquet")
from pm3rrr.study.output.mcaplog import write_mcaps
logs = [(out / f"{c.name}.mcap", f) for c, f in zip(study.controllers, frames)]
try:
    write_mcaps(logs, study.plant.derived(), workers=1)  # the baseline forked a process per log: here, counted
except TypeError:
    write_mcaps(logs, study.plant.derived())
lap("MCAP logs")
folder = Path(sys.argv[2])
from pm3rrr.study.output.read import load_results
results = load_results(folder)
lap("report: read the results")
from pm3rrr.study.report import figures
try:
    from pm3rrr.study.report.figurestyle import new_figure
except ImportError:
    from pm3rrr.study.report.figures import new_figure
new_figure("warm-up", 1, 1, (3.0, 2.0))[0].canvas.draw()
lap("report: matplotlib import and warm-up")
for name in figures.figure_names(results):
    figures.render_figure(results, name)
    lap(f"figure {name}")
try:
    from pm3rrr.study.report.studytables import report_tables
    from pm3rrr.study.report.render import render_html, render_markdown
    from pm3rrr.study.report.report import report_blocks
except ImportError:
    from pm3rrr.study.report.report import report_blocks, report_tables, render_html, render_markdown
tables = report_tables(results)
names = figures.figure_names(results)
files = {n: folder / "figures" / f"{n}.png" for n in names}
blocks = report_blocks(results, tables, names)
render_markdown(results, blocks, files); render_html(results, blocks, files)
lap("report: tables and text (md, html)")
"""


def load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def baseline_tree(ref: str, where: Path) -> Path:
    """The package of git revision ``ref`` under ``where``: a folder for PYTHONPATH."""
    src = where / "src"
    src.mkdir(parents=True)
    archive = subprocess.run(["git", "archive", ref], cwd=ROOT, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
    pkg = where / "pkg" / "pm3rrr"
    pkg.mkdir(parents=True)
    for top in ("study", "cli", "fmu"):
        (pkg / top).symlink_to(src / top)
    return where / "pkg"


def counted(argv: list[str], env: dict) -> tuple[float, float, str]:
    """(wall s, CPU-s of the process and all it started, its stdout) of ``argv``: RUSAGE_CHILDREN around it."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode:
        sys.exit(f"{' '.join(argv)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, done.stdout


def median_of(n: int, argv: list[str], env: dict, reset=None) -> tuple[float, float]:
    runs = []
    for _ in range(n):
        if reset:
            reset()
        wall, cpu, _ = counted(argv, env)
        runs.append((wall, cpu))
    return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", default="configs/paper.yaml")
    ap.add_argument("--baseline", default="main", help="git revision to compare with (default: main)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sections", nargs="*", default=["commands", "first-use", "phases"])
    args = ap.parse_args()
    study = str((ROOT / args.study).resolve())
    tmp = Path(tempfile.mkdtemp(prefix="pm3rrr-bench-run-"))
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout
    base = subprocess.run(["git", "rev-parse", "--short", args.baseline], cwd=ROOT, capture_output=True, text=True)
    print(
        f"bench_run: {args.study}, now = {head.strip()} (this tree), baseline = {args.baseline} {base.stdout.strip()}"
    )
    print(f"{os.cpu_count()} cores, {load()}; median of {args.repeat}; CPU-s of every process")
    trees = {"baseline": baseline_tree(args.baseline, tmp / "baseline"), "now": None}
    envs = {}
    for name, tree in trees.items():
        env = {**os.environ, "PM3RRR_CACHE_DIR": str(tmp / f"cache-{name}")}
        env.pop("PYTHONPATH", None)
        if tree is not None:
            env["PYTHONPATH"] = str(tree)
        envs[name] = env
    out = {name: str(tmp / f"out-{name}") for name in trees}
    rows: dict[str, dict[str, tuple[float, float]]] = {}

    def row(label: str, name: str, value: tuple[float, float]) -> None:
        rows.setdefault(label, {})[name] = value

    def empty_cache(name: str):
        return lambda: shutil.rmtree(envs[name]["PM3RRR_CACHE_DIR"], ignore_errors=True)

    if "commands" in args.sections:
        for name in trees:
            row(
                "compile, empty cache",
                name,
                median_of(args.repeat, [PM3RRR, "compile", study], envs[name], empty_cache(name)),
            )
            counted([PM3RRR, "compile", study], envs[name])  # warm for the runs
            counted([PM3RRR, "run", study, "--out", out[name]], envs[name])
            row(
                "warm run, with the report",
                name,
                median_of(args.repeat, [PM3RRR, "run", study, "--out", out[name]], envs[name]),
            )
            row(
                "warm run, --no-report",
                name,
                median_of(args.repeat, [PM3RRR, "run", study, "--out", out[name], "--no-report"], envs[name]),
            )
        _print_rows("commands (wall s, CPU-s of all processes)", rows)
    if "first-use" in args.sections:
        rows.clear()
        env = envs["now"]
        first_ways = {
            "compile on first use": [[PM3RRR, "run", study, "--out", out["now"]]],
            "interpreted now, compiled for next time": [
                [PM3RRR, "run", study, "--out", out["now"], "--no-compile"],
                [PM3RRR, "compile", study],
            ],
        }
        for way, commands in first_ways.items():
            firsts, seconds = [], []
            for _ in range(args.repeat):
                empty_cache("now")()
                wall = cpu = 0.0
                for argv in commands:
                    w, c, _ = counted(argv, env)
                    wall, cpu = wall + w, cpu + c
                firsts.append((wall, cpu))
                seconds.append(counted([PM3RRR, "run", study, "--out", out["now"]], env)[:2])
            row(
                f"{way}: first run",
                "now",
                (statistics.median(f[0] for f in firsts), statistics.median(f[1] for f in firsts)),
            )
            row(
                f"{way}: second run",
                "now",
                (statistics.median(s[0] for s in seconds), statistics.median(s[1] for s in seconds)),
            )
        _print_rows("first use on an empty cache: the first run and the next (wall s, CPU-s, all processes)", rows)
    if "phases" in args.sections:
        print(
            f"\nphases of a warm run, one fresh process each (CPU-s of that process; median of {args.repeat}; {load()})"
        )
        script = tmp / "phases.py"
        script.write_text(PHASES)
        found: dict[str, dict[str, list[float]]] = {}
        for name in trees:
            counted([PM3RRR, "compile", study], envs[name])
            counted([PM3RRR, "run", study, "--out", out[name]], envs[name])
            for _ in range(args.repeat):
                _, _, text = counted([sys.executable, str(script), study, out[name]], envs[name])
                for line in text.splitlines():
                    if line.startswith("PHASE "):
                        phase, value = line[6:].rsplit(" ", 1)
                        found.setdefault(phase, {}).setdefault(name, []).append(float(value))
        print(f"  {'phase':44s} {'baseline':>9s} {'now':>9s}")
        totals = {name: 0.0 for name in trees}
        for phase, by in found.items():
            values = [statistics.median(by[name]) if name in by else float("nan") for name in trees]
            for name, median in zip(trees, values):
                totals[name] += 0.0 if median != median else median
            print(f"  {phase:44s} {' '.join(f'{v:9.3f}' for v in values)}")
        print(f"  {'all phases':44s} {totals['baseline']:9.3f} {totals['now']:9.3f}")
    print(f"\n{load()} afterwards")
    shutil.rmtree(tmp, ignore_errors=True)


def _medians(runs: list[tuple[float, float]]) -> tuple[float, float]:
    return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)


def _print_rows(title: str, rows: dict) -> None:
    print(f"\n{title}; {load()}")
    print(f"  {'':44s} {'baseline':>18s}   {'now':>18s}")
    for label, by in rows.items():
        cells = [f"{by[n][0]:6.1f} s {by[n][1]:6.2f} CPU-s" if n in by else f"{'–':>18s}" for n in ("baseline", "now")]
        print(f"  {label:44s} {cells[0]:>18s}   {cells[1]:>18s}")


if __name__ == "__main__":
    main()
