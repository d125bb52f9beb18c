"""Benchmark: the plant and im controller FMUs coupled through fmpy at 1e-5 s over the study.

Prints the co-simulation's wall time (issue target: at most 2 s for the paper study's 0.1 s at
1e-5 s, 10,000 communication steps) and, from the same run, its split: the per-step cost of each
FMU's ``fmi2DoStep``, of the fmpy get/set calls around them, and, as the baseline, the engine's
monolithic run of the same variant (compiled closed loop) and its metric differences, and the
same exchange through fmpy's convenience calls (the way before).

    .venv/bin/python benchmarks/bench_fmu_cosim.py [configs/paper.yaml] [--variant im] [--fmu-dir DIR]

Without ``--fmu-dir`` the two FMUs are built first into a temporary folder (about a minute).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from pm3rrr.fmu.build import build_study
from pm3rrr.fmu.comparison import metric_differences
from pm3rrr.fmu.cosim import SENSORS, TORQUES, Exchange, Fmu, cosimulate, start
from pm3rrr.fmu.definition import c_identifier
from pm3rrr.study.definitions.study import load_study
from pm3rrr.study.output.metrics import study_metrics
from pm3rrr.study.run.engine import run_variant

STEP_S = 1e-5


def machine() -> str:
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    return f"{os.cpu_count()} cores, load average {load}"


def per_step_costs(plant: Fmu, controller: Fmu, t_stop: float, step_s: float) -> dict[str, float]:
    """Seconds per communication step of each FMU's doStep and of the exchange around them (the
    calls of :func:`~pm3rrr.fmu.cosim.cosimulate`, timed call by call; outputs are not sampled)."""
    p_inst, c_inst = plant.instantiate("plant_bench"), controller.instantiate("controller_bench")
    sensors = Exchange(plant.vrs(SENSORS), controller.vrs(SENSORS))
    torques = Exchange(controller.vrs(TORQUES), plant.vrs(TORQUES))
    n = int(round(t_stop / step_s))
    spent = {"plant doStep": 0.0, "controller doStep": 0.0, "exchange (values and derivatives)": 0.0}
    clock = time.perf_counter
    try:
        start(p_inst, t_stop)
        start(c_inst, t_stop, dict(zip(SENSORS, p_inst.getReal(sensors.source))), controller)
        for k in range(n):
            t0 = clock()
            if k > 0:
                sensors.values(p_inst, c_inst)
            sensors.derivatives(p_inst, c_inst)
            torques.values(c_inst, p_inst)
            t1 = clock()
            p_inst.doStep(currentCommunicationPoint=k * step_s, communicationStepSize=step_s)
            t2 = clock()
            c_inst.doStep(currentCommunicationPoint=k * step_s, communicationStepSize=step_s)
            t3 = clock()
            spent["exchange (values and derivatives)"] += t1 - t0
            spent["plant doStep"] += t2 - t1
            spent["controller doStep"] += t3 - t2
        p_inst.terminate()
        c_inst.terminate()
    finally:
        p_inst.freeInstance()
        c_inst.freeInstance()
    return {key: value / n for key, value in spent.items()}


def fmpy_calls_per_step(plant: Fmu, controller: Fmu, t_stop: float, step_s: float, steps: int = 2000) -> float:
    """Baseline, the way before: seconds per step of the same exchange through fmpy's convenience
    calls (``getReal``/``setReal``/... build ctypes arrays at every call), the first ``steps``."""
    p_inst, c_inst = plant.instantiate("plant_fmpy"), controller.instantiate("controller_fmpy")
    sensors_p, sensors_c = plant.vrs(SENSORS), controller.vrs(SENSORS)
    tau_c, tau_p, orders = controller.vrs(TORQUES), plant.vrs(TORQUES), [1] * len(SENSORS)
    try:
        start(p_inst, t_stop)
        start(c_inst, t_stop, dict(zip(SENSORS, p_inst.getReal(sensors_p))), controller)
        t0 = time.perf_counter()
        for k in range(steps):
            if k > 0:
                c_inst.setReal(sensors_c, p_inst.getReal(sensors_p))
            c_inst.setRealInputDerivatives(sensors_c, orders, p_inst.getRealOutputDerivatives(sensors_p, orders))
            p_inst.setReal(tau_p, c_inst.getReal(tau_c))
            p_inst.doStep(currentCommunicationPoint=k * step_s, communicationStepSize=step_s)
            c_inst.doStep(currentCommunicationPoint=k * step_s, communicationStepSize=step_s)
        return (time.perf_counter() - t0) / steps
    finally:
        p_inst.freeInstance()
        c_inst.freeInstance()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", nargs="?", default="configs/paper.yaml")
    parser.add_argument("--variant", default="im")
    parser.add_argument("--fmu-dir", type=Path, default=None, help="folder with plant.fmu and <variant>.fmu")
    args = parser.parse_args()
    study = load_study(args.study)
    spec = study.controller(args.variant)
    t_stop = study.simulation.t_stop_s
    print(
        f"machine: {machine()}; study {study.name}, variant {spec.name}, {t_stop} s at {STEP_S} s "
        f"({int(round(t_stop / STEP_S))} communication steps)"
    )
    with tempfile.TemporaryDirectory() as scratch:
        fmu_dir = args.fmu_dir
        if fmu_dir is None:
            t0 = time.perf_counter()
            build_study(study, Path(scratch), variants=[spec.name], closed_loop=False)
            fmu_dir = Path(scratch)
            print(f"built plant.fmu and {c_identifier(spec.name)}.fmu in {time.perf_counter() - t0:.1f} s")
        plant, controller = Fmu.open(fmu_dir / "plant.fmu"), Fmu.open(fmu_dir / f"{c_identifier(spec.name)}.fmu")
        output_times = np.round(np.arange(0.0, t_stop + STEP_S / 2, 1e-4), 10)
        run = cosimulate(plant, controller, spec.name, t_stop, STEP_S, output_times, torque_extrapolation=True)
        print(
            f"\nco-simulation through fmpy (cosimulate: sensor derivatives handed over, torque extrapolated, "
            f"the coupling docs/fmu.md recommends at 1e-5 s): {run.wall_time_s:.2f} s wall (target <= 2 s)"
        )
        costs = per_step_costs(plant, controller, t_stop, STEP_S)
        total = sum(costs.values())
        print(
            "per communication step, timed call by call: "
            + " | ".join(f"{k} {v * 1e6:.1f} us" for k, v in costs.items())
            + f" | sum {total * 1e6:.1f} us"
        )
        print(
            f"baseline: the same exchange through fmpy's getReal/setReal calls: "
            f"{fmpy_calls_per_step(plant, controller, t_stop, STEP_S) * 1e6:.1f} us per step"
        )
    t0 = time.perf_counter()
    mono = run_variant(study, spec, compiled=True)
    wall = time.perf_counter() - t0
    diffs = metric_differences(study_metrics(run.timeseries, study), study_metrics(mono.timeseries, study))
    print(
        f"baseline: the engine's monolithic run of {spec.name} (compiled closed loop, Radau): {wall:.2f} s wall "
        f"including the load or build"
    )
    worst = diffs.sort_values("diff_pct", ascending=False).head(3)
    print(
        "largest metric differences, co-simulation vs engine: "
        + "; ".join(f"{row.signal} {row.metric} {row.diff_pct:.3g} %" for row in worst.itertuples())
    )
    print(f"machine at the end: {machine()}")


if __name__ == "__main__":
    main()
