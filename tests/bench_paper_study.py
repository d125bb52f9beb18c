"""Benchmark (not a test): time the paper study per variant and print solver statistics.

    .venv/bin/python tests/bench_paper_study.py [configs/paper.yaml] [--repeat N]

Prints, per variant, the model build time, the integration wall time (best of N)
and the solver's steps, nfev, njev and nlu, plus the cost of one closed-loop
derivative and Jacobian evaluation.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from pm3rrr.study.closedloop import ClosedLoop
from pm3rrr.study.controller import build_controller
from pm3rrr.study.engine import absolute_tolerances
from pm3rrr.study.plant import PlantModel
from pm3rrr.study.solver import integrate
from pm3rrr.study.spec import load_study


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", nargs="?", default="configs/paper.yaml")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    study = load_study(args.study)
    plant = PlantModel(study.plant)
    sim = study.simulation
    print(f"study {study.name}: t_stop = {sim.t_stop_s} s, {sim.method}, rtol = {sim.rtol}, "
          f"atol_scale = {sim.atol_scale}")
    header = f"{'variant':8} {'build s':>8} {'solve s':>8} {'steps':>6} {'nfev':>6} {'njev':>5} {'nlu':>5} " \
             f"{'rhs us':>8} {'jac ms':>7}"
    print(header)
    total = 0.0
    for spec in study.controllers:
        t0 = time.perf_counter()
        loop = ClosedLoop(plant, build_controller(study, spec))
        build = time.perf_counter() - t0
        y0 = loop.initial_state(study.trajectory.build().evaluate([0.0])[0, 0])
        best = None
        for _ in range(args.repeat):
            traj = integrate(loop.derivative, loop.jacobian, y0, sim.t_stop_s, t_eval=study.output_times(),
                             method=sim.method, rtol=sim.rtol, atol=absolute_tolerances(study))
            if best is None or traj.stats.wall_time_s < best.wall_time_s:
                best = traj.stats
        n = 200
        t0 = time.perf_counter()
        for _ in range(n):
            loop.derivative(0.03, y0)
        rhs_us = (time.perf_counter() - t0) / n * 1e6
        t0 = time.perf_counter()
        for _ in range(20):
            loop.jacobian(0.03, y0)
        jac_ms = (time.perf_counter() - t0) / 20 * 1e3
        total += build + best.wall_time_s
        print(f"{spec.name:8} {build:8.2f} {best.wall_time_s:8.2f} {best.steps:6d} {best.nfev:6d} {best.njev:5d} "
              f"{best.nlu:5d} {rhs_us:8.0f} {jac_ms:7.2f}")
    print(f"total build + solve: {total:.2f} s  (numpy {np.__version__})")


if __name__ == "__main__":
    main()
