"""Run controller variants of a study: build, integrate, sample ground truth (SPEC 8).

``run_variant`` returns a :class:`VariantRun` holding the time series (columns of
:mod:`~pm3rrr.study.columns`) and the solver statistics; a solver failure marks
that run failed (with the time and the diverging states) without touching the
others.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pandas as pd

from . import columns as C
from .closedloop import TYPICAL_SIZE, ClosedLoop
from .controller import build_controller
from .kinematics import KinematicsError
from .plant import PlantModel
from .solver import SolverFailure, SolverStats, integrate
from .spec import ControllerSpec, Study


@dataclass
class VariantRun:
    name: str
    spec: ControllerSpec
    status: str  # "ok" | "failed"
    timeseries: pd.DataFrame | None
    stats: SolverStats | None
    build_time_s: float
    error: str | None = None
    failed_at_s: float | None = None


def _rigid_poses(plant: PlantModel, theta: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Ground-truth eta = FK_rigid(theta) along a run, warm-started sample to sample."""
    out = np.empty_like(theta)
    guess = np.asarray(start, float)
    for k, th in enumerate(theta):
        guess = plant.kinematics.forward_rigid(th, guess)
        out[k] = guess
    return out


def sample_timeseries(study: Study, loop: ClosedLoop, times: np.ndarray, states: np.ndarray) -> pd.DataFrame:
    """Turn closed-loop states on the output grid into the study's time-series table."""
    plant, spec = loop.plant, loop.controller.spec
    ref = study.trajectory.build().evaluate(times)[:, 0, :]
    x = states[:, 0:12]
    theta, theta_dot = (np.array(a).T for a in plant._motor.map(len(times))(x.T, *plant._extra_values))
    ctrl = loop.controller_outputs(times, states)
    pose = x[:, 0:3]
    rigid = _rigid_poses(plant, theta, pose[0])
    kin, pot = (np.array(e).ravel() for e in plant._energy.map(len(times))(x.T, *plant._extra_values))
    no_fast = spec.kind == "bs"
    nan3 = np.full((len(times), 3), np.nan)
    data = C.time_key_columns(times)
    blocks = {
        "ref": ref, "pose": pose, "rigid": rigid, "elastic": pose - rigid, "error": pose - ref,
    }
    for prefix, arr in blocks.items():
        data.update(dict(zip(C.pose_columns(prefix), arr.T)))
    legs = {
        ("theta", "rad"): theta, ("theta_dot", "rad_s"): theta_dot,
        ("curvature", "per_m"): x[:, 3:6], ("curvature_rate", "per_m_s"): x[:, 9:12],
        ("manifold_curvature", "per_m"): nan3 if no_fast else ctrl["manifold_curvature"],
        ("tau", "nm"): ctrl["tau"], ("tau0_", "nm"): ctrl["tau0"], ("tau2_", "nm"): ctrl["tau2"],
        ("tauf_", "nm"): ctrl["tauf"],
        ("xf1_hat", ""): nan3 if no_fast else ctrl["xf1"], ("xf2_hat", ""): nan3 if no_fast else ctrl["xf2"],
        ("xf1_true", ""): ctrl["xf1_measured"], ("xf2_true", ""): ctrl["xf2_true"],
    }
    for (prefix, unit), arr in legs.items():
        data.update(dict(zip(C.leg_columns(prefix, unit), arr.T)))
    data["energy_j"] = kin + pot
    data["power_w"] = np.einsum("ij,ij->i", ctrl["tau"], theta_dot)
    frame = pd.DataFrame(data)
    frame.insert(0, "variant", spec.name)
    return frame[C.timeseries_columns()]


def absolute_tolerances(study: Study) -> np.ndarray:
    """atol per closed-loop state, scaled to each state's typical size (SPEC 8)."""
    return study.simulation.atol_scale * TYPICAL_SIZE


def run_variant(study: Study, spec: ControllerSpec, plant: PlantModel | None = None) -> VariantRun:
    """Build and integrate one controller variant on the study's plant."""
    plant = plant or PlantModel(study.plant, condition_limit=study.condition_limit)
    start = time.perf_counter()
    loop = ClosedLoop(plant, build_controller(study, spec))
    build = time.perf_counter() - start
    times = study.output_times()
    y0 = loop.initial_state(study.trajectory.build().evaluate([0.0])[0, 0])
    sim = study.simulation
    try:
        traj = integrate(loop.derivative, loop.jacobian, y0, sim.t_stop_s, t_eval=times, method=sim.method,
                         rtol=sim.rtol, atol=absolute_tolerances(study), state_names=loop.state_names)
        frame = sample_timeseries(study, loop, traj.t, traj.x)
    except SolverFailure as exc:
        return VariantRun(spec.name, spec, "failed", None, exc.stats, build, str(exc), exc.t_fail_s)
    except KinematicsError as exc:
        return VariantRun(spec.name, spec, "failed", None, None, build,
                          f"the platform left the workspace: {exc}")
    return VariantRun(spec.name, spec, "ok", frame, traj.stats, build)


def run_study(study: Study, variants: list[str] | None = None,
              progress: Callable[[str, str], None] | None = None) -> list[VariantRun]:
    """Run the named variants (default: all) in the study's order.

    ``progress(name, event)`` is called with event "start" and then "ok" or "failed".
    """
    wanted = variants or [c.name for c in study.controllers]
    for name in wanted:
        study.controller(name)  # raises KeyError naming the known variants
    plant = PlantModel(study.plant, condition_limit=study.condition_limit)
    runs = []
    for name in wanted:
        if progress:
            progress(name, "start")
        run = run_variant(study, study.controller(name), plant)
        runs.append(run)
        if progress:
            progress(name, run.status)
    return runs
