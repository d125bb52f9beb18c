"""Benchmark (not a test): the paper study's integration against its peers, in CPU time.

    .venv/bin/python benchmarks/bench_paper_study.py [configs/paper.yaml] [--repeat N] [--sections S ...]

Prints, in one run on this machine (so the ratios hold under its load), CPU-seconds beside wall
time and the load average:

* ``integration``: per variant and integrator, the solve's CPU (best of N, this process), steps,
  nfev (radau5's includes its finite-difference Jacobians), njev, and the largest deviation of the
  platform x and the elastic x from a tight reference (scipy Radau, rtol 1e-10, exact Jacobian) [um];
  the integrators: radau5 (the compiled C integrator, the default), scipy Radau with the exact
  Jacobian (compiled right-hand side), scipy Radau with scipy's finite-difference Jacobian, scipy
  Radau interpreted (CasADi's virtual machine, the engine before radau5) and SUNDIALS CVODES through
  CasADi (its virtual machine); and the largest relative difference of every metric of radau5's run
  from the interpreted scipy run's;
* ``modes``: bs on the 3-mode plant with foreshortening (0.07 s), radau5 (scipy Radau with
  ``--slow-baselines``: about 100 CPU-s);
* ``sampled``: each variant on a board at 10 kHz (torque held, observer discretized) against the
  continuous run, solve and whole run (load, solve, sampling, metrics), CPU;
* ``commands``: ``pm3rrr compile`` into an empty cache and a warm compiled ``pm3rrr run``, each a
  subprocess whose CPU (it and all its children) is read from ``RUSAGE_CHILDREN``.

The 100-run sweep through Dask (CPU per run, client included) is ``benchmarks/bench_sweep.py``.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.definitions.study import PlantVariantSpec, load_study
from pm3rrr.study.model.kinematics import Kinematics
from pm3rrr.study.output.metrics import study_metrics
from pm3rrr.study.report.fidelity import plant_study
from pm3rrr.study.run import batch, engine
from pm3rrr.study.run import columns as C
from pm3rrr.study.systems.compiler import compile_system
from pm3rrr.study.systems.solver import integrate

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("integration", "modes", "sampled", "commands")
SAMPLE_RATE_HZ = 10_000.0


def machine() -> str:
    import casadi

    load = os.getloadavg()
    return (
        f"{os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; "
        f"casadi {casadi.__version__}, numpy {np.__version__}, python {sys.version.split()[0]}"
    )


def _cpu(call):
    """(result, CPU-s of this process, wall s)."""
    c0, w0 = time.process_time(), time.perf_counter()
    out = call()
    return out, time.process_time() - c0, time.perf_counter() - w0


def _best(call, repeat: int):
    runs = [_cpu(call) for _ in range(repeat)]
    out = runs[-1][0]
    return out, min(r[1] for r in runs), min(r[2] for r in runs)


def _scipy(study, loop, *, jac=True, rtol=None, atol_scale=None):
    sim = study.simulation
    atol = (atol_scale or sim.atol_scale) * loop.system.typical_sizes
    return integrate(
        loop.derivative,
        loop.jacobian if jac else None,
        loop.initial_state(),
        sim.t_stop_s,
        t_eval=study.output_times(),
        method="Radau",
        rtol=rtol or sim.rtol,
        atol=atol,
    )


def _cvodes(study, loop):
    """The loop through CasADi's CVODES (BDF, CasADi's AD Jacobian, its virtual machine), states scaled
    by their typical sizes so one abstol is the engine's per-state atol; time is a state."""
    import casadi as ca

    sx = loop._dynamics.expand()
    scale = ca.DM(loop.system.typical_sizes)
    z, tau = ca.SX.sym("z", loop.system.n_states), ca.SX.sym("tau")
    xdot = sx(tau, z * scale, ca.DM.zeros(loop.system.n_inputs), ca.DM(loop.params), ca.DM.zeros(0))[0]
    sim = study.simulation
    grid = study.output_times()
    integ = ca.integrator(
        "cv",
        "cvodes",
        {"x": ca.vertcat(z, tau), "ode": ca.vertcat(xdot / scale, 1.0)},
        0.0,
        grid[1:],
        {"reltol": sim.rtol, "abstol": sim.atol_scale},
    )
    z0 = np.r_[loop.initial_state() / loop.system.typical_sizes, 0.0]
    out = integ(x0=z0)
    zs = np.array(out["xf"]).T[:, :-1]
    stats = integ.stats()
    x = np.vstack([z0[:-1], zs]) * loop.system.typical_sizes
    return x, stats


def _deviation_um(loop, times, x, reference) -> tuple[float, float]:
    """Largest |platform x - reference| and |elastic x - reference| over the run [um]."""
    a, b = loop.outputs_along(times, x), loop.outputs_along(times, reference)
    return (
        1e6 * float(np.abs(a["plant.pose"][:, 0] - b["plant.pose"][:, 0]).max()),
        1e6 * float(np.abs(a["plant.elastic"][:, 0] - b["plant.elastic"][:, 0]).max()),
    )


def _metric_difference(study, a, b) -> float:
    ma, mb = study_metrics(a, study)["value"].to_numpy(), study_metrics(b, study)["value"].to_numpy()
    return float((np.abs(ma - mb) / np.maximum(np.abs(mb), 1e-12)).max())


def integration(study, repeat: int) -> None:
    print(
        f"\n{'variant':8} {'integrator':28} {'CPU s':>8} {'wall s':>8} {'steps':>6} {'nfev':>6} {'njev':>5} "
        f"{'dev x um':>9} {'dev el um':>9}"
    )
    times = study.output_times()
    for spec in study.controllers:
        loop, _ = engine.prepare_variant(study, spec, compiled=True)
        vm, _ = engine.prepare_variant(study, spec, compiled=False)
        ref = _scipy(study, loop, rtol=1e-10, atol_scale=1e-10)
        rows = [
            ("radau5 (compiled C)", lambda: engine.solve_loop(study, loop, times, "radau5")),
            ("scipy Radau, exact J, C rhs", lambda: _scipy(study, loop)),
            ("scipy Radau, FD J, C rhs", lambda: _scipy(study, loop, jac=False)),
            ("scipy Radau, interpreted", lambda: _scipy(study, vm)),
        ]
        solutions = {}
        for label, call in rows:
            sol, cpu, wall = _best(call, repeat if "FD" not in label else 1)
            solutions[label] = sol
            dx, de = _deviation_um(loop, times, sol.x, ref.x)
            s = sol.stats
            print(
                f"{spec.name:8} {label:28} {cpu:8.3f} {wall:8.3f} {s.steps:6d} {s.nfev:6d} {s.njev:5d} "
                f"{dx:9.4f} {de:9.4f}"
            )
        try:
            (x, st), cpu, wall = _best(lambda: _cvodes(study, vm), 1)
            dx, de = _deviation_um(loop, times, x, ref.x)
            print(
                f"{spec.name:8} {'CVODES (CasADi VM)':28} {cpu:8.3f} {wall:8.3f} {st.get('nsteps', 0):6d} "
                f"{st.get('nfevals', 0):6d} {st.get('njevals', 0):5d} {dx:9.4f} {de:9.4f}"
            )
        except RuntimeError as exc:
            print(f"{spec.name:8} {'CVODES (CasADi VM)':28} failed: {str(exc).splitlines()[0][:80]}")
        kin = Kinematics(study.plant.derived(), condition_limit=study.condition_limit)
        new = engine.sample_timeseries(loop, kin, spec, times, solutions["radau5 (compiled C)"].x)
        old = engine.sample_timeseries(vm, kin, spec, times, solutions["scipy Radau, interpreted"].x)
        print(
            f"{'':8} metrics, radau5 against the interpreted scipy run: largest relative difference "
            f"{_metric_difference(study, new, old):.2e}"
        )


def modes(study, slow_baselines: bool) -> None:
    plant = PlantVariantSpec(name="modes3_fs", modes_per_link=3, foreshortening=True)
    rich = plant_study(study, plant)
    data = rich.model_dump(mode="json")
    data["simulation"]["t_stop_s"] = 0.07
    rich = type(rich).model_validate(data)
    spec = rich.controller("bs")
    _, build_cpu, _ = _cpu(lambda: batch.compile_study(rich, ["bs"]))
    print(f"\n3-mode plant with foreshortening, bs, 0.07 s (compile: {build_cpu:.1f} CPU-s in this process)")
    loop, _ = engine.prepare_variant(rich, spec, compiled=True)
    sol, cpu, wall = _best(lambda: engine.solve_loop(rich, loop, rich.output_times(), "radau5"), 1)
    s = sol.stats
    print(f"  radau5: {cpu:.2f} CPU-s, {wall:.2f} s wall, {s.steps} steps, {s.nfev} nfev, {s.njev} njev, {s.nlu} LU")
    if slow_baselines:
        sol_b, cpu, wall = _best(lambda: _scipy(rich, loop), 1)
        s = sol_b.stats
        dx, de = _deviation_um(loop, rich.output_times(), sol.x, sol_b.x)
        print(
            f"  scipy Radau, exact J, C rhs: {cpu:.2f} CPU-s, {s.steps} steps, {s.nfev} nfev, {s.njev} njev; "
            f"radau5 - scipy: platform x {dx:.3f} um, elastic x {de:.3f} um"
        )


def sampled(study, repeat: int) -> None:
    period = 1.0 / SAMPLE_RATE_HZ
    print(
        f"\nthe controller on a board at {SAMPLE_RATE_HZ / 1e3:g} kHz (torque held, observer discretized) "
        "against the continuous loop (radau5, CPU-s of this process)"
    )
    print(
        f"{'variant':8} {'solve cont.':>11} {'solve 10k':>10} {'ratio':>6} {'run cont.':>10} {'run 10k':>8} "
        f"{'ratio':>6} {'steps':>6} {'d tau max %':>11}"
    )
    # sp with the observer off (the m_dot ablation): no continuous fast dynamics between instants
    ablation = study.controller("sp").model_copy(update={"name": "sp_noobs", "observer": False})
    for spec in [*study.controllers, ablation]:
        loop = closed_loop_system(study, spec, period)
        compile_system(loop.system, loop.values, batch.check_state(loop))
        continuous = closed_loop_system(study, spec)
        compile_system(continuous.system, continuous.values, batch.check_state(continuous))
        cont, cpu_c, _ = _best(lambda: engine.run_variant(study, spec), repeat)
        held, cpu_s, _ = _best(lambda: engine.run_variant(study, spec, sample_period_s=period), repeat)
        tau = C.leg_columns("tau", "nm")
        peak = np.abs(cont.timeseries[tau].to_numpy()).max()
        d_peak = 100 * (np.abs(held.timeseries[tau].to_numpy()).max() / peak - 1)
        print(
            f"{spec.name:8} {cont.stats.wall_time_s:11.3f} {held.stats.wall_time_s:10.3f} "
            f"{held.stats.wall_time_s / cont.stats.wall_time_s:6.1f} {cpu_c:10.3f} {cpu_s:8.3f} {cpu_s / cpu_c:6.1f} "
            f"{held.stats.steps:6d} {d_peak:11.2f}"
        )
    # the realistic board of configs/digital.yaml (delay, encoders, filtered velocity, noisy gauges
    # through an ADC and an anti-alias filter, torque limit, current loop) at the same rate
    digital = load_study(ROOT / "configs" / "digital.yaml")
    assert digital.implementation is not None, "configs/digital.yaml has a board"
    board = digital.implementation.model_copy(update={"sample_rate_hz": SAMPLE_RATE_HZ})
    on_board = digital.model_copy(update={"implementation": board})
    print(f"\nconfigs/digital.yaml's board at {SAMPLE_RATE_HZ / 1e3:g} kHz against the continuous loop (whole run)")
    print(f"{'variant':8} {'run cont.':>10} {'run board':>10} {'ratio':>6} {'steps':>6}")
    for spec in study.controllers:
        batch.compile_study(on_board, [spec.name])
        cont, cpu_c, _ = _best(lambda: engine.run_variant(study, spec), repeat)
        run, cpu_b, _ = _best(lambda: engine.run_variant(on_board, on_board.controller(spec.name)), repeat)
        print(f"{spec.name:8} {cpu_c:10.3f} {cpu_b:10.3f} {cpu_b / cpu_c:6.1f} {run.stats.steps:6d}")


def _subprocess_cpu(cmd: list[str], env: dict) -> tuple[float, float, int]:
    """(CPU-s of the command and all its children, wall s, exit code)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    code = subprocess.run(cmd, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, wall, code


def commands(study_file: Path) -> None:
    exe = str(Path(sys.executable).with_name("pm3rrr"))
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "PM3RRR_CACHE_DIR": str(Path(tmp) / "cache")}
        print("\ncommands (each a subprocess; CPU of it and every process it starts)")
        cpu, wall, code = _subprocess_cpu([exe, "compile", str(study_file)], env)
        print(f"  pm3rrr compile {study_file}, empty cache: {cpu:.1f} CPU-s, {wall:.1f} s wall (exit {code})")
        out = Path(tmp) / "out"
        for label in ("first run after compile", "warm compiled run"):
            cpu, wall, code = _subprocess_cpu([exe, "run", str(study_file), "--out", str(out)], env)
            print(f"  pm3rrr run {study_file}, {label}: {cpu:.1f} CPU-s, {wall:.1f} s wall (exit {code})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", default=str(ROOT / "configs" / "paper.yaml"))
    ap.add_argument("--repeat", type=int, default=3, help="best of N for the timed solves")
    ap.add_argument("--sections", nargs="*", default=list(SECTIONS), choices=SECTIONS)
    ap.add_argument("--slow-baselines", action="store_true", help="scipy Radau on the 3-mode plant (~100 CPU-s)")
    args = ap.parse_args()
    study = load_study(args.study)
    sim = study.simulation
    print(machine())
    print(f"study {study.name}: t_stop = {sim.t_stop_s} s, rtol = {sim.rtol}, atol_scale = {sim.atol_scale}")
    batch.compile_study(study)
    if "integration" in args.sections:
        integration(study, args.repeat)
    if "modes" in args.sections:
        modes(study, args.slow_baselines)
    if "sampled" in args.sections:
        sampled(study, args.repeat)
    if "commands" in args.sections:
        commands(Path(args.study))
    print(f"\nload average at the end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
