"""A closed-loop FMU: plant and one controller variant in one FMU -- "the paper's system".

Composed exactly as ``study/closedloop.py`` does: the controller sees theta, theta_dot (from the
plant state through the plant's motor map), m, its observer state and the plant pose as the Newton
start of its rigid FK (so there is no discrete memory), and the true mdot (read only by the
observer-off ablation); its torque, plus an optional disturbance input per motor, drives the plant.

States: the plant's 12 (6 + 6 n with n modes per link; the controller reads its strain gauges) and the
observer's 6.  Parameters: the plant's physical parameters (fixed),
then the controller's tunable vector (gains tunable; trajectory and controller-model parameters
fixed).  The plant starts at rest at the trajectory start (``trajectory_start``), straight links,
the observer per SPEC 4.  Co-Simulation integrates each communication step with internal Radau IIA
sub-steps of at most ``cs_max_substep_s``, so any communication step keeps the engine's accuracy.
"""
from __future__ import annotations

import casadi as ca

from pm3rrr.study.control.controller import (CONTROLLER_OUTPUTS, N_OBSERVER, OBSERVER_STATES, OUTPUT_NAMES, build_controller,
                                     initial_observer_state)
from pm3rrr.study.model.parameters import N_PARAMETERS
from pm3rrr.study.model.plant import PLANT_OUTPUTS, PlantModel, gauge_readings, plant_states
from pm3rrr.study.spec.study import ControllerSpec, Study
from pm3rrr.study.model.trajectory import reference_expressions

from .controller_fmu import FMU_NAMES, controller_parameter_variables
from .definition import (FmuDefinition, c_identifier, make_functions, port_variables, pose_variables, signal_variable,
                         standard_symbols, vector_variables)
from .plant_fmu import plant_parameter_variables

CLOSEDLOOP_MAX_SUBSTEP_S = 5e-5
CLOSEDLOOP_STEP_SIZE_S = 1e-3

#: the outputs the study's time-series table is made of (fmu.cosim.to_timeseries)
TIMESERIES_OUTPUTS = (
    [f"{p}_{a}" for p in ("pose", "eta", "ref") for a in ("x", "y", "phi")]
    + [f"{k}[{i}]" for k in ("theta", "theta_dot", "m", "m_dot", "manifold_curvature", "tau", "tau0", "tau2", "tauf",
                             "xf1_hat", "xf2_hat", "xf1_measured") for i in (1, 2, 3)]
)


def identifier_of(spec: ControllerSpec) -> str:
    return f"closedloop_{c_identifier(spec.name)}"


def closedloop_definition(study: Study, spec: ControllerSpec) -> FmuDefinition:
    """The closed-loop FMU of controller variant ``spec`` of ``study``."""
    plant = PlantModel(study.plant, condition_limit=study.condition_limit, tunable=True)
    ctrl = build_controller(study, spec, tunable=True)
    plant_params = plant_parameter_variables(study.plant)
    ctrl_params = controller_parameter_variables(study, spec, ctrl.param_names, ctrl.param_values,
                                                 ctrl.param_descriptions)
    parameters = plant_params + ctrl_params
    index = {v.name: k for k, v in enumerate(parameters)}
    inputs = vector_variables("tau_disturbance", "N.m", "torque disturbance added to the controller's torque at "
                              "motor {i} (optional; 0 = the paper's system)", start=0.0)
    fast = " (zero for bs)" if spec.kind == "bs" else ""
    plant_port = {port.name: port for port in PLANT_OUTPUTS}
    ctrl_port = {port.name: port for port in CONTROLLER_OUTPUTS}
    output_blocks = [  # the parts' ports where the loop passes them on; the loop's own signals
        port_variables(plant_port["pose"]),
        pose_variables("ref", "desired pose X_d(t)"),
        pose_variables("elastic", "elastic displacement p - eta"),
        pose_variables("error", "tracking error p - X_d"),
        port_variables(ctrl_port["tau"], note=" (without the disturbance)"),
        *(port_variables(plant_port[name]) for name in ("m", "m_dot", "theta", "theta_dot")),
        pose_variables("eta", "rigid pose FK_rigid(theta)"),
        *(port_variables(ctrl_port[name], FMU_NAMES.get(name), fast if name in FMU_NAMES else "")
          for name in ("tau0", "tau2", "tauf", "xf1", "xf2", "xf1_measured", "manifold_curvature")),
    ]
    outputs = [v for block in output_blocks for v in block]
    n, n_q = plant.modes_per_link, plant.n_q  # the study's plant structure: 2 n_q plant states
    n_plant_states = 2 * n_q
    states = ([signal_variable(s, nominal=s.typical) for s in plant_states(n)]
              + [signal_variable(s, nominal=s.typical) for s in OBSERVER_STATES])

    n_y = n_plant_states + N_OBSERVER
    t, y, u, p, d = standard_symbols((n_y, len(inputs), len(parameters), 0))
    physical, pc = p[:N_PARAMETERS], p[N_PARAMETERS:]
    x, xhat = y[:n_plant_states], y[n_plant_states:]
    theta, theta_dot = plant.motor_function(x, physical)
    gauges, gauge_rates = gauge_readings(x[3:n_q], n), gauge_readings(x[n_q + 3:], n)  # the strain gauges
    outs = dict(zip(OUTPUT_NAMES, ctrl.function(t, theta, theta_dot, gauges, xhat, x[0:3], gauge_rates, pc)))
    xdot = plant.rhs(x, outs["tau"] + u, physical)
    ydot = ca.vertcat(xdot, outs["xhat_dot"])
    start_at = index["trajectory_start[1]"]
    start = p[start_at:start_at + 3]
    disp = p[index["trajectory_displacement[1]"]:index["trajectory_displacement[1]"] + 3]
    ref = reference_expressions(t, start, disp, p[index["trajectory_duration_s"]])[0]
    pose, eta = x[0:3], outs["eta"]
    values = [pose, ref, pose - eta, pose - ref, outs["tau"], gauges, gauge_rates, theta, theta_dot, eta, outs["tau0"],
              outs["tau2"], outs["tauf"], outs["xf1"], outs["xf2"], outs["xf1_measured"], outs["manifold_curvature"]]
    y_out = ca.vertcat(*values)
    first_measured = sum(len(b) for b in output_blocks[:15])

    def initial(core, t, y, u, p, d):
        """At rest at the trajectory start, straight links; the observer by the one initial rule."""
        x0 = ca.vertcat(p[start_at:start_at + 3], ca.SX.zeros(n_plant_states - 3))
        out0 = core(t, ca.vertcat(x0, ca.SX.zeros(N_OBSERVER)), u, p, d)[1]
        return ca.vertcat(x0, initial_observer_state(spec.kind, out0[first_measured:first_measured + 3])), ca.SX(0, 1)

    identifier = identifier_of(spec)
    functions = make_functions(f"pm3_{identifier}_", (t, y, u, p, d), xdot=ydot, y=y_out,
                               d_next=ca.SX(0, 1), initial=initial)
    return FmuDefinition(
        identifier=identifier, model_name=f"pm3rrr_{study.name}_closedloop_{spec.name}",
        description=f"Closed loop of study {study.name}: flexible-link 3RRR plant with controller {spec.name} "
                    f"({spec.kind}: {spec.label or spec.kind}) and its trajectory; optional torque disturbance "
                    "inputs; pose, reference, elastic displacement, tracking error, torques and curvatures out",
        parameters=parameters, inputs=inputs, outputs=outputs, states=states, memory=[],
        functions=functions, max_substep_s=CLOSEDLOOP_MAX_SUBSTEP_S, stop_time_s=study.simulation.t_stop_s,
        step_size_s=CLOSEDLOOP_STEP_SIZE_S, tolerance=study.simulation.rtol,
        extra={"kind": spec.kind, "observer": spec.observer, "role": "closedloop", "variant": spec.name},
    )
