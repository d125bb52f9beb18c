"""The closed loop: plant, sensors and controller wired by port name (SPEC 2.5, 4, 8).

State (x, xhat): the plant's 12 states (6 + 6 n with n modes per link) and the observer's 6.
The controller sees only theta, theta_dot and the strain gauges' m (and, in the "observer off"
ablation, their rate); on a richer plant m is the curvature at the gauge read as the one-mode
coordinate (:func:`~pm3rrr.study.model.plant.gauge_readings`), so the wiring is the same for every plant.
Its rigid forward kinematics starts Newton from the plant pose p: only a start
value within a few mm of the answer; the converged eta depends on theta alone.
The Jacobian is the chain rule over the plant's and the controller's Jacobians
(:func:`~pm3rrr.study.systems.system.connect`).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .controller import ControllerStructure, controller_system, initial_observer_state
from pm3rrr.study.model.kinematics import Kinematics
from pm3rrr.study.model.plant import plant_system, rest_state
from pm3rrr.study.spec.study import ControllerSpec, Study
from pm3rrr.study.systems.system import System, connect

#: the sensors of SPEC 2.5 and the torque, as wires "consumer.input": "producer.output"
SENSOR_WIRES = {
    "controller.theta": "plant.theta",
    "controller.theta_dot": "plant.theta_dot",
    "controller.m": "plant.m",
    "controller.m_dot": "plant.m_dot",  # read only by the observer-off ablation
    "controller.eta_guess": "plant.pose",  # Newton start of the controller's FK
    "plant.tau": "controller.tau",
}


def closed_loop_system(study: Study, spec: ControllerSpec) -> tuple[System, np.ndarray]:
    """Plant and controller ``spec`` connected; returns the system and its parameter values."""
    plant, plant_values = plant_system(study.plant)
    ctrl, ctrl_values = controller_system(study, spec)
    s = ControllerStructure.of(spec)
    name = f"loop_{s.kind}" + ("" if s.observer else "_noobs") + ("" if s.switching == "sat" else "_sign") + \
        ("" if s.stiffness_cancelling else "_nc")
    loop = connect(name, {"plant": plant, "controller": ctrl}, SENSOR_WIRES)
    return loop, np.concatenate([plant_values, ctrl_values])


def initial_state(study: Study, spec: ControllerSpec, kinematics: Kinematics,
                  xf1_measured_at: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Plant at rest at the trajectory's start with straight links; observer per SPEC 4.

    ``xf1_measured_at(x0)`` is the controller's X_f1 from the gauges at the plant state x0 (the
    initial observer rule of :func:`~pm3rrr.study.control.controller.initial_observer_state` reads it)."""
    pose = study.trajectory.build().evaluate([0.0])[0, 0]
    kinematics.check_pose(pose)
    x0 = rest_state(pose, study.plant.modes_per_link)
    return np.concatenate([x0, initial_observer_state(spec.kind, np.asarray(xf1_measured_at(x0), float).ravel())])
