"""The closed loop: plant, controller, actuator and tracking error wired by port name (SPEC 2.5, 4, 8).

State (x, xhat): the plant's 12 states (6 + 6 n with n modes per link) and the observer's 6.
The controller sees only theta, theta_dot and the strain gauges' m (and, in the "observer off"
ablation, their rate); on a richer plant m is the curvature at the gauge read as the one-mode
coordinate (:func:`~pm3rrr.study.model.plant.gauge_readings`), so the wiring is the same for every
plant.  Its rigid forward kinematics starts Newton from the plant pose p: only a start value within
a few mm of the answer; the converged eta depends on theta alone.  The actuator adds an optional
torque disturbance (the loop's one input, zero in the paper's system); the tracking part gives
e = p - X_d.  The Jacobian is the chain rule over the parts' Jacobians
(:func:`~pm3rrr.study.systems.system.connect`).
"""

from __future__ import annotations

import casadi as ca

from pm3rrr.study.definitions.implementation import ImplementationSpec
from pm3rrr.study.definitions.study import ControllerSpec, Study
from pm3rrr.study.model.plant import PLANT_OUTPUTS, plant_system
from pm3rrr.study.systems.system import (
    BoundSystem,
    Port,
    System,
    connect_bound,
    make_system_functions,
    pose_port,
    vector_port,
)

from .controller import CONTROLLER_OUTPUTS, controller_system
from .digital import digital_loop_system
from .variants import ControllerStructure

#: the sensors of SPEC 2.5 and the torque path, as wires "consumer.input": "producer.output"
LOOP_WIRES = {
    "controller.theta": "plant.theta",
    "controller.theta_dot": "plant.theta_dot",
    "controller.m": "plant.m",
    "controller.m_dot": "plant.m_dot",  # read by the observer-off ablation (and the xf2_true output)
    "controller.eta_guess": "plant.pose",  # Newton start of the controller's FK
    "actuator.command": "controller.tau",
    "plant.tau": "actuator.tau",
    "tracking.pose": "plant.pose",
    "tracking.reference": "controller.reference",
}
#: the loop with the controller on a board (:mod:`.digital`): the same wires (the board's ``tau`` is its
#: drives' torque, the law's is ``tau_law``), and the board's truth input m_true (the ground truth of
#: X_f1) from the gauges
BOARD_WIRES = {**LOOP_WIRES, "controller.m_true": "plant.m"}


ACTUATOR_INPUTS = (
    vector_port("command", "N.m", "torque command of motor {i}"),
    vector_port("disturbance", "N.m", "torque disturbance added at motor {i} (0 = the paper's system)"),
)
ACTUATOR_OUTPUTS = (vector_port("tau", "N.m", "applied joint torque of motor {i}"),)
TRACKING_INPUTS = (pose_port("pose", "platform pose p"), pose_port("reference", "desired pose X_d"))
TRACKING_OUTPUTS = (pose_port("error", "tracking error p - X_d"),)
#: each part's output ports (what the loop's outputs are made of, whatever the plant's structure)
PART_OUTPUTS = {
    "plant": PLANT_OUTPUTS,
    "controller": CONTROLLER_OUTPUTS,
    "actuator": ACTUATOR_OUTPUTS,
    "tracking": TRACKING_OUTPUTS,
}


def loop_output_ports() -> dict[str, Port]:
    """The closed loop's output ports as :func:`connect` names them (``part.port``, signals
    ``part.<signal>``: a closed-loop FMU's output variables), without building a loop."""
    return {p.name: p for part, ports in PART_OUTPUTS.items() for p in (port.prefixed(part) for port in ports)}


def _static(name: str, inputs, outputs, law) -> System:
    """A system without states or parameters whose outputs are ``law(*inputs)``."""

    def build():
        t, x, p, d = ca.SX.sym("t"), ca.SX.sym("x", 0), ca.SX.sym("p", 0), ca.SX.sym("d", 0)
        u = ca.SX.sym("u", sum(port.size for port in inputs))
        pieces, k = [], 0
        for port in inputs:
            pieces.append(u[k : k + port.size])
            k += port.size
        return make_system_functions(name, (t, x, u, p, d), ca.SX(0, 1), law(*pieces))

    return System(name, (), tuple(inputs), tuple(outputs), (), {"static": name}, build)


def actuator_system() -> BoundSystem:
    """The motors' drives: the applied torque is the command plus a disturbance [N m]."""
    system = _static("actuator", ACTUATOR_INPUTS, ACTUATOR_OUTPUTS, lambda command, disturbance: command + disturbance)
    return BoundSystem(system, [])


def tracking_system() -> BoundSystem:
    """The tracking error e = p - X_d [m, m, rad]."""
    system = _static("tracking", TRACKING_INPUTS, TRACKING_OUTPUTS, lambda pose, reference: pose - reference)
    return BoundSystem(system, [])


def closed_loop_system(study: Study, spec: ControllerSpec, sample_period_s: float | None = None) -> BoundSystem:
    """Plant and controller ``spec`` connected, the plant starting at rest at the trajectory's start.

    With the study's ``implementation:`` section, the controller runs on a board (:mod:`.digital`):
    sampled at the instants k T, its torque held (the engine's compiled integrator updates the
    loop's memory at the instants).  ``sample_period_s`` [s]: a board with ideal sensors and this
    period, whatever the study says."""
    if sample_period_s is not None:
        study = study.model_copy(update={"implementation": ImplementationSpec(sample_rate_hz=1.0 / sample_period_s)})
    parts = {
        "plant": plant_system(study.plant, study.trajectory.build().start),
        "controller": controller_system(study, spec),
        "actuator": actuator_system(),
        "tracking": tracking_system(),
    }
    if study.implementation is not None:
        return digital_loop_system(study, spec, parts, BOARD_WIRES)
    return connect_bound(f"loop_{ControllerStructure.of(spec).name}", parts, LOOP_WIRES)
