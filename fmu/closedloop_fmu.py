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

from pm3rrr.study.controller import N_OBSERVER, OBSERVER_STATES, OUTPUT_NAMES, build_controller, initial_observer_state
from pm3rrr.study.parameters import N_PARAMETERS
from pm3rrr.study.plant import PlantModel, gauge_readings, plant_states
from pm3rrr.study.spec import ControllerSpec, Study
from pm3rrr.study.trajectory import reference_expressions

from .controller_fmu import XF2_UNIT, controller_parameter_variables
from .definition import (FmuDefinition, Variable, c_identifier, make_functions, pose_variables, standard_symbols,
                         vector_variables)
from .plant_fmu import plant_parameter_variables
from .units import unit_of_name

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
    output_blocks = [
        pose_variables("pose", "platform pose p"),
        pose_variables("ref", "desired pose X_d(t)"),
        pose_variables("elastic", "elastic displacement p - eta"),
        pose_variables("error", "tracking error p - X_d"),
        vector_variables("tau", "N.m", "joint torque command of leg {i} (without the disturbance)"),
        vector_variables("m", "1/m", "root curvature of active link {i}"),
        vector_variables("m_dot", "1/(m.s)", "root curvature rate of active link {i}"),
        vector_variables("theta", "rad", "motor angle of leg {i}"),
        vector_variables("theta_dot", "rad/s", "motor rate of leg {i}"),
        pose_variables("eta", "rigid pose FK_rigid(theta)"),
        vector_variables("tau0", "N.m", "backstepping (slow) torque of leg {i}"),
        vector_variables("tau2", "N.m", "applied eps^2 tau2 corrective torque of leg {i}"),
        vector_variables("tauf", "N.m", "sliding-mode fast torque of leg {i}"),
        vector_variables("xf1_hat", "N.m2", "fast variable X_f1 used by the control law, leg {i}" + fast),
        vector_variables("xf2_hat", "", "fast velocity X_f2 used by the control law, leg {i}" + fast + XF2_UNIT),
        vector_variables("xf1_measured", "N.m2", "X_f1 from the strain gauges, leg {i}"),
        vector_variables("manifold_curvature", "1/m", "curvature on the manifold, leg {i}"),
    ]
    outputs = [v for block in output_blocks for v in block]
    n, n_q = plant.modes_per_link, plant.n_q  # the study's plant structure: 2 n_q plant states
    n_plant_states = 2 * n_q
    states = ([Variable(s.name, s.description, unit_of_name(s.name), nominal=s.typical) for s in plant_states(n)]
              + [Variable(s.name, s.description + (XF2_UNIT if "xf2" in s.name else ""),
                          "N.m2" if "xf1" in s.name else "", nominal=s.typical) for s in OBSERVER_STATES])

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
