"""The FMUs of a study: the plant, each controller variant and each closed loop, as exports of the
systems the engine runs (:mod:`.export`).

* ``plant.fmu``: the flexible plant of the study's structure (modes per link, foreshortening):
  joint torques in; motor angles and rates, the strain gauges' readings and rates, the platform
  pose, the rigid pose, the elastic displacement and the energies out.  Parameters: the physical
  parameters and the initial pose (at rest, straight links).  Serves output derivatives.
* ``<variant>.fmu``: one controller: theta, theta_dot, m, m_dot in (their start values: the plant at
  rest at the trajectory start); the torque, its parts, the observer's estimates, eta and X_d out.
  Its rigid FK starts Newton from the last eta, its discrete memory
  (:func:`~pm3rrr.study.systems.system.memory_loop`).  The trajectory is built in; gains tunable.
* ``closedloop_<variant>.fmu``: plant, controller, actuator and tracking error wired as the engine
  wires them (:mod:`~pm3rrr.study.control.closedloop`); its one input is the torque disturbance.

For a study with an ``implementation:`` section the controller FMU is the controller on the board
(:func:`~pm3rrr.study.control.board.board_system`, as the engine runs it) and the closed-loop FMU
the sampled-data loop (:mod:`~pm3rrr.study.control.digital`): sampled FMUs, whose memory changes
at the instants k T only, T their parameter ``board_sample_period_s`` (docs/fmu.md).
"""

from __future__ import annotations

import numpy as np

from pm3rrr.study.control.board import BOARD_PARAMETERS, board_system
from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.control.controller import controller_system
from pm3rrr.study.definitions.study import ControllerSpec, Study
from pm3rrr.study.model.plant import plant_description, plant_system
from pm3rrr.study.systems.connect import memory_loop
from pm3rrr.study.systems.system import BoundSystem

from .definition import FmuDefinition, c_identifier
from .export import system_definition

#: the Co-Simulation sub-step bounds (``cs_max_substep_s``) and default communication steps [s]
PLANT_MAX_SUBSTEP_S, PLANT_STEP_SIZE_S = 5e-5, 1e-4
CONTROLLER_MAX_SUBSTEP_S, CONTROLLER_STEP_SIZE_S = 1e-5, 1e-5
CLOSEDLOOP_MAX_SUBSTEP_S, CLOSEDLOOP_STEP_SIZE_S = 5e-5, 1e-3
#: the controller FMUs' Newton start settles by this many FK solves from the trajectory start
NEWTON_START_SETTLING = 2
#: the board's parameter that holds its sample period T [s] (the board's first number)
SAMPLE_PERIOD = BOARD_PARAMETERS[0].name


def identifier_of(spec: ControllerSpec) -> str:
    """The closed-loop FMU's model identifier (and file stem) of a variant."""
    return f"closedloop_{c_identifier(spec.name)}"


def _experiment(study: Study) -> dict:
    return {"stop_time_s": study.simulation.t_stop_s, "tolerance": study.simulation.rtol}


def plant_definition(study: Study) -> FmuDefinition:
    """The plant FMU of a study (its plant parameters and the trajectory's start pose as start values)."""
    return system_definition(
        plant_system(study.plant, study.trajectory.build().start),
        identifier="plant",
        model_name=f"pm3rrr_{study.name}_plant",
        description=f"Flexible-link planar 3RRR manipulator ({plant_description(study.plant)}; study {study.name}): "
        "joint torques in, motor angles, curvatures, platform pose, rigid pose and elastic displacement out",
        max_substep_s=PLANT_MAX_SUBSTEP_S,
        step_size_s=PLANT_STEP_SIZE_S,
        output_derivatives=True,
        **_experiment(study),
    )


def home_sensor_values(study: Study) -> np.ndarray:
    """The motor angles theta [rad] of the plant at rest at the trajectory start (straight links); the
    rates and curvatures there are zero."""
    plant = plant_system(study.plant, study.trajectory.build().start)
    x0, _ = plant.initial_state()
    return plant.evaluate(0.0, x0)["theta"]


def controller_definition(study: Study, spec: ControllerSpec) -> FmuDefinition:
    """The FMU of controller variant ``spec`` of ``study`` (on its board, with ``implementation:``)."""
    if study.implementation is not None:
        return board_definition(study, spec)
    controller = controller_system(study, spec)
    start = tuple(f"trajectory_start[{k}]" for k in (1, 2, 3))
    with_memory = memory_loop(controller.system, "eta_guess", "eta", start, NEWTON_START_SETTLING)
    theta0 = home_sensor_values(study)  # start values: the plant at rest at the home pose
    return system_definition(
        BoundSystem(with_memory, controller.values),
        identifier=c_identifier(spec.name),
        model_name=f"pm3rrr_{study.name}_{spec.name}",
        description=f"Controller {spec.name} ({spec.kind}: {spec.label or spec.kind}) of study {study.name}: "
        "motor angles, rates and curvatures in, joint torques out; the trajectory is built in",
        max_substep_s=CONTROLLER_MAX_SUBSTEP_S,
        step_size_s=CONTROLLER_STEP_SIZE_S,
        input_starts={f"theta[{i}]": float(theta0[i - 1]) for i in (1, 2, 3)},
        extra={"kind": spec.kind, "observer": spec.observer},
        **_experiment(study),
    )


def board_definition(study: Study, spec: ControllerSpec) -> FmuDefinition:
    """The FMU of controller variant ``spec`` on the study's board: the board system as the engine
    runs it; its inputs are the plant's signals (``m_true``, ``m_dot``: the truth for the ground-truth
    outputs, ``eta_guess``: the rigid FK's Newton start, wire the plant's pose)."""
    board = board_system(study, spec)
    theta0 = home_sensor_values(study)
    start = study.trajectory.build().start
    starts = {f"theta[{i}]": float(theta0[i - 1]) for i in (1, 2, 3)}
    starts |= {f"eta_guess_{a}": float(v) for a, v in zip(("x", "y", "phi"), start)}
    defn = system_definition(
        board,
        identifier=c_identifier(spec.name),
        model_name=f"pm3rrr_{study.name}_{spec.name}_board",
        description=f"Controller {spec.name} ({spec.kind}: {spec.label or spec.kind}) of study {study.name} on a "
        "controller board: at each instant k T it samples motor angles, rates and gauges, computes the law and holds "
        "the torque command; the trajectory is built in",
        max_substep_s=CONTROLLER_MAX_SUBSTEP_S,
        step_size_s=CONTROLLER_STEP_SIZE_S,
        input_starts=starts,
        extra={"kind": spec.kind, "observer": spec.observer, "board": True},
        sample_period_parameter=SAMPLE_PERIOD,
        **_experiment(study),
    )
    defn.step_size_s = defn.sample_period_s or CONTROLLER_STEP_SIZE_S  # a board's step: its sample period
    return defn


def closedloop_definition(study: Study, spec: ControllerSpec) -> FmuDefinition:
    """The closed-loop FMU of controller variant ``spec`` of ``study`` (the sampled-data loop, with
    ``implementation:``)."""
    board = study.implementation is not None
    return system_definition(
        closed_loop_system(study, spec),
        identifier=identifier_of(spec),
        model_name=f"pm3rrr_{study.name}_closedloop_{spec.name}",
        description=f"Closed loop of study {study.name}: flexible-link 3RRR plant with controller {spec.name} "
        f"({spec.kind}: {spec.label or spec.kind}) and its trajectory; optional torque disturbance "
        "inputs; pose, reference, elastic displacement, tracking error, torques and curvatures out",
        max_substep_s=CLOSEDLOOP_MAX_SUBSTEP_S,
        step_size_s=CLOSEDLOOP_STEP_SIZE_S,
        extra={
            "kind": spec.kind,
            "observer": spec.observer,
            "role": "closedloop",
            "variant": spec.name,
            "board": board,
        },
        sample_period_parameter=f"controller.{SAMPLE_PERIOD}" if board else None,
        **_experiment(study),
    )
