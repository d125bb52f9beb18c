"""A controller FMU: one variant of ``study/controller.py`` (bs, sp, im ...), sensors in, torques out.

Continuous states: the 6 observer states (X^f1, X^f2); for ``bs`` they stay at zero.  Inputs: theta,
theta_dot, m (and the true mdot when the variant's observer is switched off); their start values are
the plant's sensor values at rest at the home pose (the trajectory start), so the FMU initialises in
any importer; the observer's initial state follows the inputs set by fmi2ExitInitializationMode.  Discrete memory: the
last rigid pose eta, the Newton start of the controller's rigid FK, updated at every accepted step.
Parameters: the controller's tunable vector (gains -- tunable --, eps^2 scale, trajectory, the
controller-model plant parameters -- fixed).  The trajectory lives in the controller; its start
pose is also the FK's first Newton start.
"""
from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from pm3rrr.study.control.controller import (CONTROLLER_INPUTS, CONTROLLER_OUTPUTS, N_OBSERVER, OBSERVER_STATES, OUTPUT_NAMES,
                                     build_controller, initial_observer_state)
from pm3rrr.study.spec.study import ControllerSpec, Study
from pm3rrr.study.model.trajectory import reference_expressions

from .bounds import controller_bounds
from .definition import (FmuDefinition, c_identifier, Variable, make_functions, port_variables, pose_variables,
                         signal_variable, standard_symbols)
from .plant_fmu import plant_parameter_variables
from .units import unit_of_name

CONTROLLER_MAX_SUBSTEP_S = 1e-5
CONTROLLER_STEP_SIZE_S = 1e-5
GAIN_UNITS = {"gain_c1": "1/s", "gain_c2": "1/s"}  # the others act on the scaled fast subsystem: "1"
#: FMU names of the controller ports whose FMU variables are named otherwise
FMU_NAMES = {"xf1": "xf1_hat", "xf2": "xf2_hat"}
POSE_UNITS = ("m", "m", "rad")


def _parameter_unit(name: str) -> str:
    if name in GAIN_UNITS:
        return GAIN_UNITS[name]
    if name.startswith(("trajectory_start[", "trajectory_displacement[")):
        return POSE_UNITS[int(name.split("[")[1].rstrip("]")) - 1]
    return unit_of_name(name)


def home_sensor_values(study: Study) -> np.ndarray:
    """The motor angles theta [rad] of the plant at rest at the trajectory start (straight links); the
    rates and curvatures there are zero."""
    from pm3rrr.study.model.plant import PlantModel

    plant = PlantModel(study.plant, condition_limit=study.condition_limit)
    theta, _ = plant.motor(plant.rest_state(study.trajectory.build().start))
    return np.asarray(theta, dtype=float)


def controller_parameter_variables(study: Study, spec: ControllerSpec, names, values, descriptions) -> list[Variable]:
    """The controller's tunable vector as FMU parameters (gains tunable, the rest fixed)."""
    model = {v.name: v for v in plant_parameter_variables(spec.controller_plant(study.plant), prefix="model_")}
    out = []
    for name, value, text in zip(names, values, descriptions):
        if name in model:
            base = model[name]
            out.append(Variable(name, text, base.unit, float(value), base.minimum, base.maximum))
            continue
        out.append(Variable(name, text, _parameter_unit(name), float(value), *controller_bounds(name),
                            tunable=name.startswith("gain_")))
    return out


def controller_definition(study: Study, spec: ControllerSpec) -> FmuDefinition:
    """The FMU of controller variant ``spec`` of ``study``."""
    ctrl = build_controller(study, spec, tunable=True)
    parameters = controller_parameter_variables(study, spec, ctrl.param_names, ctrl.param_values,
                                                ctrl.param_descriptions)
    index = {n: k for k, n in enumerate(ctrl.param_names)}
    theta0 = home_sensor_values(study)  # start values: the plant at rest at the home pose
    port = {p.name: p for p in (*CONTROLLER_INPUTS, *CONTROLLER_OUTPUTS)}
    inputs = (port_variables(port["theta"])
              + port_variables(port["theta_dot"], start=0.0) + port_variables(port["m"], start=0.0))
    inputs[0:3] = [dataclasses.replace(v, start=float(theta0[k])) for k, v in enumerate(inputs[0:3])]
    if not spec.observer:
        inputs += port_variables(port["m_dot"], start=0.0)
    fast = " (zero for bs)" if spec.kind == "bs" else ""
    # the controller system's output ports, in the FMU's order (its value references); X_f1, X_f2
    # carry the estimate's hat in their FMU names
    output_blocks = [(name, port_variables(port[name], FMU_NAMES.get(name), fast if name in FMU_NAMES else ""))
                     for name in ("tau", "tau0", "tau2", "tauf", "xf1", "xf2", "xf1_measured", "eta",
                                  "manifold_curvature")]
    outputs = [v for _, block in output_blocks for v in block] + pose_variables("ref", "desired pose X_d(t)")
    states = [signal_variable(s, nominal=s.typical) for s in OBSERVER_STATES]
    memory = pose_variables("eta_memory", "last rigid pose (Newton start of the rigid FK)")

    n_u = len(inputs)
    t, x, u, p, d = standard_symbols((N_OBSERVER, n_u, len(parameters), 3))
    mdot = u[9:12] if not spec.observer else ca.SX.zeros(3)
    args = [t, u[0:3], u[3:6], u[6:9], x, d, mdot, p]
    outs = dict(zip(OUTPUT_NAMES, ctrl.function(*args)))
    start = p[index["trajectory_start[1]"]:index["trajectory_start[1]"] + 3]
    disp = p[index["trajectory_displacement[1]"]:index["trajectory_displacement[1]"] + 3]
    ref = reference_expressions(t, start, disp, p[index["trajectory_duration_s"]])[0]
    y = ca.vertcat(*[outs[key] for key, _ in output_blocks], ref)
    measured = slice(sum(len(b) for k, b in output_blocks[:6]), sum(len(b) for k, b in output_blocks[:7]))

    def initial(core, t, x, u, p, d):
        """Two warm-started FK solves from the trajectory start, then the one initial observer rule."""
        zero = ca.SX.zeros(N_OBSERVER)
        eta = p[index["trajectory_start[1]"]:index["trajectory_start[1]"] + 3]
        for _ in range(2):
            eta = core(t, zero, u, p, eta)[2]
        y0 = core(t, zero, u, p, eta)[1]
        return initial_observer_state(spec.kind, y0[measured]), eta

    identifier = c_identifier(spec.name)
    functions = make_functions(f"pm3_{identifier}_", (t, x, u, p, d), xdot=outs["xhat_dot"],
                               jac=ctrl.jacobian(*args), y=y, d_next=outs["eta"], initial=initial)
    return FmuDefinition(
        identifier=identifier, model_name=f"pm3rrr_{study.name}_{spec.name}",
        description=f"Controller {spec.name} ({spec.kind}: {spec.label or spec.kind}) of study {study.name}: "
                    "motor angles, rates and curvatures in, joint torques out; the trajectory is built in",
        parameters=parameters, inputs=inputs, outputs=outputs, states=states, memory=memory,
        functions=functions, max_substep_s=CONTROLLER_MAX_SUBSTEP_S, stop_time_s=study.simulation.t_stop_s,
        step_size_s=CONTROLLER_STEP_SIZE_S, tolerance=study.simulation.rtol,
        extra={"kind": spec.kind, "observer": spec.observer},
    )
