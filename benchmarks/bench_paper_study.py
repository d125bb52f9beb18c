"""Benchmark (not a test): the paper study's solve phase, its baselines, and build-once-run-many.

    .venv/bin/python benchmarks/bench_paper_study.py [configs/paper.yaml] [--repeat N] [--runs N] [--e2e] [--fmu]

Prints, in one run on this machine (so the ratios hold under its load):
* the compile time of each variant's closed loop (``pm3rrr compile``; once, into the cache);
* per variant: load/build time, solve time (best of N) interpreted and compiled, steps, nfev, njev,
  nlu, the cost of one closed-loop derivative (both ways) and one Jacobian; beside it the same loop
  with a finite-difference Jacobian (scipy's) and, with ``--cvodes``, SUNDIALS CVODES through
  CasADi, each with the largest relative difference of its metrics;
* the solve phase of all variants one after another and in two worker processes (``--workers 2``);
* N im runs with the platform mass varied (one structure, built or loaded once), compiled and
  interpreted: runs/s;
* with ``--e2e``: ``pm3rrr run`` end to end with an empty cache, a warm one, and a warm one with
  the compiled loops, and the phase split;
* with ``--fmu``: ``pm3rrr fmu build --no-closed-loop`` (plant, bs, sp, im, im_nc): per FMU its
  build time and lines of C, the wall time and the largest compiler's peak memory.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from pm3rrr.study.model.kinematics import Kinematics
from pm3rrr.study.output.metrics import study_metrics
from pm3rrr.study.run import batch, engine
from pm3rrr.study.spec.study import load_study
from pm3rrr.study.systems.solver import integrate


def machine() -> str:
    load = os.getloadavg()
    import casadi

    return (
        f"{os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; "
        f"casadi {casadi.__version__}, numpy {np.__version__}, python {sys.version.split()[0]}"
    )


def _solve(study, spec, loop, jac=True):
    kin = Kinematics(study.plant.derived(), condition_limit=study.condition_limit)

    y0 = loop.initial_state()
    sim = study.simulation
    traj = integrate(
        loop.derivative,
        loop.jacobian if jac else None,
        y0,
        sim.t_stop_s,
        t_eval=study.output_times(),
        method=sim.method,
        rtol=sim.rtol,
        atol=engine.absolute_tolerances(study, loop.system),
    )
    return traj, engine.sample_timeseries(loop, kin, spec, traj.t, traj.x)


def _metric_diff(study, a: pd.DataFrame, b: pd.DataFrame) -> float:
    ma, mb = study_metrics(a, study), study_metrics(b, study)
    rel = np.abs(ma["value"].to_numpy() - mb["value"].to_numpy()) / np.maximum(np.abs(mb["value"].to_numpy()), 1e-12)
    return float(rel.max())


def per_variant(study, path, repeat: int, cvodes: bool) -> None:
    print(
        f"\n{'variant':8} {'load s':>7} {'solve s':>8} {'compiled':>8} {'steps':>6} {'nfev':>6} {'njev':>5} "
        f"{'nlu':>5} {'rhs us':>7} {'compiled':>8} {'jac ms':>7} | {'FD-jac s':>8} {'steps':>6} {'d metric':>9}"
    )
    for spec in study.controllers:
        loop, load_s = engine.prepare_variant(study, spec, compiled=False)
        fast, _ = engine.prepare_variant(study, spec, compiled=True)
        best, frame = None, None
        for _ in range(repeat):
            traj, frame = _solve(study, spec, loop)
            best = traj.stats if best is None or traj.stats.wall_time_s < best.wall_time_s else best
        assert best is not None
        compiled_s = min(_solve(study, spec, fast)[0].stats.wall_time_s for _ in range(repeat))
        y = np.r_[study.trajectory.build().start, np.zeros(15)]
        rhs_us = [_time(lambda lp=lp, y=y: lp.derivative(0.03, y), 200) * 1e6 for lp in (loop, fast)]
        jac_ms = _time(lambda loop=loop, y=y: loop.jacobian(0.03, y), 5) * 1e3
        fd_traj, fd_frame = _solve(study, spec, loop, jac=False)
        print(
            f"{spec.name:8} {load_s:7.2f} {best.wall_time_s:8.2f} {compiled_s:8.2f} {best.steps:6d} {best.nfev:6d} "
            f"{best.njev:5d} {best.nlu:5d} {rhs_us[0]:7.0f} {rhs_us[1]:8.0f} {jac_ms:7.1f} | "
            f"{fd_traj.stats.wall_time_s:8.2f} {fd_traj.stats.steps:6d} {_metric_diff(study, fd_frame, frame):9.1e}"
        )
        if cvodes:
            print(f"{'':8} CVODES: {_cvodes(study, spec, loop, frame)}")


def _time(call, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        call()
    return (time.perf_counter() - t0) / n


def compile_all(study) -> None:
    reports = batch.compile_study(study)
    print(
        "\ncompile (gcc -O2, once per structure): "
        + ", ".join(f"{r.system} {'cached' if r.already else f'{r.seconds:.1f} s, {r.c_lines} lines'}" for r in reports)
    )


def _cvodes(study, spec, loop, reference: pd.DataFrame) -> str:
    """The same closed loop through CasADi's CVODES (BDF, its own AD Jacobian), time as a state."""
    import casadi as ca

    fn = loop._dynamics
    y, tau = ca.MX.sym("y", loop.system.n_states), ca.MX.sym("tau")
    ode = ca.vertcat(fn(tau, y, ca.DM.zeros(loop.system.n_inputs), ca.DM(loop.params), ca.DM.zeros(0))[0], 1.0)
    grid = study.output_times()
    sim = study.simulation
    t0 = time.perf_counter()
    integ = ca.integrator(
        "cv",
        "cvodes",
        {"x": ca.vertcat(y, tau), "ode": ode},
        0.0,
        grid,
        {"reltol": sim.rtol, "abstol": sim.atol_scale * 1e-3},
    )
    x0 = loop.initial_state()
    try:
        xs = np.array(integ(x0=np.r_[x0, 0.0])["xf"]).T[:, :-1]
    except RuntimeError as exc:
        return f"failed ({str(exc).splitlines()[0][:80]})"
    wall = time.perf_counter() - t0
    kin = Kinematics(study.plant.derived(), condition_limit=study.condition_limit)
    frame = engine.sample_timeseries(loop, kin, spec, grid, xs)
    return f"{wall:.2f} s (incl. setup), d metric {_metric_diff(study, frame, reference):.1e}"


def solve_phase(study) -> None:
    names = [c.name for c in study.controllers]
    for n in names:  # warm this process's and the disk cache first
        engine.prepare_variant(study, study.controller(n))
    for workers in (1, 2):
        t0 = time.perf_counter()
        runs = batch.run_study(study, names, workers=workers)
        wall = time.perf_counter() - t0
        print(
            f"\nsolve phase, all {len(names)} variants (compiled where cached), {workers} worker(s): {wall:.2f} s "
            f"wall including sampling; solves {', '.join(f'{r.name} {r.stats.wall_time_s:.2f}' for r in runs)} s"
        )


def many_runs(study, runs: int) -> None:
    spec = study.controller("im")
    t0 = time.perf_counter()
    engine.prepare_variant(study, spec)
    first = time.perf_counter() - t0
    masses = np.linspace(0.4, 0.6, runs)
    for compiled in (True, False):
        t0 = time.perf_counter()
        for mass in masses:
            varied = study.model_copy(update={"plant": study.plant.scaled(platform_mass_kg=float(mass))})
            run = engine.run_variant(varied, spec, compiled=compiled)
            assert run.status == "ok", run.error
        per = (time.perf_counter() - t0) / runs
        print(
            f"\n{runs} im runs {'compiled' if compiled else 'interpreted'}, platform mass {masses[0]:.2f}.."
            f"{masses[-1]:.2f} kg: first load/build {first:.2f} s, then {per:.2f} s per run ({1 / per:.2f} runs/s; "
            f"each solves and samples the full 0.1 s)"
        )


_PHASES = """
import time, sys
t0 = time.perf_counter()
import pm3rrr.cli.main  # noqa: F401  (typer, casadi, pandas, scipy: what the command imports)
from pm3rrr.study.run import engine
from pm3rrr.study.report.drawing import drawing_processes
from pm3rrr.study.report.report import write_report
from pm3rrr.study.output.write import write_results
from pm3rrr.study.spec.study import load_study
t1 = time.perf_counter()
with drawing_processes() as pool:  # as `pm3rrr run`: they import matplotlib while this process solves
    study = load_study(sys.argv[1])
    build = solve = 0.0
    runs = []
    for spec in study.controllers:
        a = time.perf_counter()
        engine.prepare_variant(study, spec)
        b = time.perf_counter()
        runs.append(engine.run_variant(study, spec))
        build += b - a
        solve += runs[-1].stats.wall_time_s
    t2 = time.perf_counter()
    write_results(study, runs, sys.argv[2], sys.argv[1])
    t3 = time.perf_counter()
    write_report(sys.argv[2], pool=pool)
    t4 = time.perf_counter()
print(f"imports {t1 - t0:.2f} | build/load {build:.2f} | solve {solve:.2f} | sampling+checks "
      f"{t2 - t1 - build - solve:.2f} | writing {t3 - t2:.2f} | figures+report {t4 - t3:.2f} | total {t4 - t0:.2f} s")
"""


def end_to_end(path: str) -> None:
    cli = str(Path(sys.executable).with_name("pm3rrr"))
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "PM3RRR_CACHE_DIR": cache}
        for label, extra in (("empty cache", []), ("warm cache", []), ("warm cache, one worker", ["--workers", "1"])):
            t0 = time.perf_counter()
            subprocess.run([cli, "run", path, "--out", out, *extra], env=env, check=True, capture_output=True)
            print(f"pm3rrr run {path}, {label}: {time.perf_counter() - t0:.1f} s")
        phases = subprocess.run(
            [sys.executable, "-c", _PHASES, path, out + "/phases"], env=env, check=True, capture_output=True, text=True
        ).stdout.strip()
        print(f"phase split, warm cache, one process: {phases}")
        t0 = time.perf_counter()
        subprocess.run([cli, "compile", path], env=env, check=True, capture_output=True)
        print(f"pm3rrr compile {path}: {time.perf_counter() - t0:.1f} s")
        t0 = time.perf_counter()
        subprocess.run([cli, "run", path, "--out", out], env=env, check=True, capture_output=True)
        print(f"pm3rrr run {path}, warm cache with the compiled loops: {time.perf_counter() - t0:.1f} s")
        phases = subprocess.run(
            [sys.executable, "-c", _PHASES, path, out + "/phases"], env=env, check=True, capture_output=True, text=True
        ).stdout.strip()
        print(f"phase split, compiled, one process: {phases}")


def fmu_build(path: str) -> None:
    import resource

    cli = str(Path(sys.executable).with_name("pm3rrr"))
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        done = subprocess.run(
            [cli, "fmu", "build", path, "--out", out, "--no-closed-loop"], check=True, capture_output=True, text=True
        )
        wall = time.perf_counter() - t0
        peak_gb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1e6
        print(f"\npm3rrr fmu build --no-closed-loop: {wall:.1f} s wall, largest process {peak_gb:.2f} GB")
        import zipfile

        for fmu in sorted(Path(out).glob("*.fmu")):
            with zipfile.ZipFile(fmu) as zf:
                lines = sum(
                    zf.read(n).count(b"\n")
                    for n in zf.namelist()
                    if n.startswith("sources/pm3")
                    or (n.startswith("sources/") and n.endswith(".c") and "glue" not in n and "radau" not in n)
                )
            print(f"  {fmu.name}: {lines} lines of generated C")
        print("  " + " ".join(line.strip() for line in done.stdout.splitlines() if ".fmu" in line))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", nargs="?", default="configs/paper.yaml")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--cvodes", action="store_true")
    parser.add_argument("--e2e", action="store_true")
    parser.add_argument("--fmu", action="store_true")
    args = parser.parse_args()
    study = load_study(args.study)
    print(f"machine: {machine()}")
    sim = study.simulation
    print(
        f"study {study.name}: t_stop = {sim.t_stop_s} s, {sim.method}, rtol = {sim.rtol}, atol_scale = {sim.atol_scale}"
    )
    compile_all(study)
    per_variant(study, args.study, args.repeat, args.cvodes)
    solve_phase(study)
    many_runs(study, args.runs)
    if args.e2e:
        end_to_end(args.study)
    if args.fmu:
        fmu_build(args.study)
    print(f"machine at the end: {machine()}")


if __name__ == "__main__":
    main()
