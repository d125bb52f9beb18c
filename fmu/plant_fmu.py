"""The plant FMU: the flexible 3RRR of ``study/plant.py`` (SPEC 2), torques in, sensors and pose out.

Its structure is the study's plant (``plant.modes_per_link`` and ``plant.foreshortening``): the states
are the plant's (:func:`~pm3rrr.study.model.plant.plant_states`), and m, mdot are the strain gauges' readings
(:func:`~pm3rrr.study.model.plant.gauge_readings`), as the controllers read them.
Parameters: the plant's physical parameters (``PlantParameters`` vector, fixed) and the initial pose
(at rest, straight links, SPEC 2.3).  Inputs: the joint torques.  Outputs: theta, theta_dot, m, mdot,
the platform pose p, the rigid pose eta = FK_rigid(theta) (unrolled Newton started from the last
eta, which is the FMU's discrete memory) and the elastic displacement p - eta.
"""
from __future__ import annotations

import annotated_types
import casadi as ca

from pm3rrr.study.model import kinematics
from pm3rrr.study.model.parameters import N_PARAMETERS, VECTOR_FIELDS, PlantParameters, vector_names
from pm3rrr.study.model.plant import PLANT_INPUTS, PLANT_OUTPUTS, PlantModel, gauge_readings, plant_description, plant_states, symbolic_parameters
from pm3rrr.study.spec.study import Study

from .bounds import POSE_BOUNDS, plant_bounds
from .definition import FmuDefinition, Variable, make_functions, port_variables, pose_variables, signal_variable, standard_symbols
from .units import unit_of_name

PLANT_MAX_SUBSTEP_S = 5e-5
PLANT_STEP_SIZE_S = 1e-4


def _lower_bound(field_name: str) -> float:
    """The pydantic lower bound of a PlantParameters field (-inf if none)."""
    for meta in PlantParameters.model_fields[field_name].metadata:
        if isinstance(meta, (annotated_types.Gt, annotated_types.Ge)):
            return float(getattr(meta, "gt", None) if isinstance(meta, annotated_types.Gt) else meta.ge)
    return -float("inf")


def plant_parameter_variables(params: PlantParameters, prefix: str = "") -> list[Variable]:
    """The PlantParameters vector as fixed FMU parameters, with units, descriptions and bounds."""
    values = params.to_vector()
    names = vector_names()
    out, k = [], 0
    for field_name, n in VECTOR_FIELDS:
        field = PlantParameters.model_fields[field_name]
        lo, hi = plant_bounds(field_name)
        lo = max(lo, _lower_bound(field_name))
        for _ in range(n):
            out.append(Variable(prefix + names[k], field.description or field_name, unit_of_name(names[k]),
                                float(values[k]), lo, hi))
            k += 1
    return out


def plant_definition(study: Study) -> FmuDefinition:
    """The plant FMU of a study (its plant parameters and the trajectory's start pose as start values)."""
    plant = PlantModel(study.plant, condition_limit=study.condition_limit, tunable=True)
    start_pose = study.trajectory.build().start
    parameters = plant_parameter_variables(study.plant) + [
        Variable("initial_x_m", "initial platform x (at rest, straight links)", "m", float(start_pose[0]),
                 *POSE_BOUNDS[0]),
        Variable("initial_y_m", "initial platform y", "m", float(start_pose[1]), *POSE_BOUNDS[1]),
        Variable("initial_phi_rad", "initial platform rotation", "rad", float(start_pose[2]), *POSE_BOUNDS[2]),
    ]
    inputs = port_variables(PLANT_INPUTS[0], start=0.0)
    port = {p.name: p for p in PLANT_OUTPUTS}
    outputs = (  # the plant system's ports; the FMU's FK starts from its memory, not from p
        [v for name in ("theta", "theta_dot", "m", "m_dot", "pose") for v in port_variables(port[name])]
        + pose_variables("eta", "rigid pose FK_rigid(theta)")
        + pose_variables("elastic", "elastic displacement p - eta")
    )
    n, n_q = plant.modes_per_link, plant.n_q
    states = [signal_variable(s, nominal=s.typical) for s in plant_states(n)]
    memory = pose_variables("eta_memory", "last rigid pose (Newton start of the rigid FK)")

    t, x, u, p, d = standard_symbols((2 * n_q, 3, len(parameters), 3))
    physical = p[:N_PARAMETERS]
    theta_fn = ca.Function("motor", [plant.state, plant.param_symbols], [plant.terms.theta, plant.terms.theta_dot])
    fk_params, fk_derived = symbolic_parameters()
    theta_sym, guess_sym = ca.SX.sym("theta", 3), ca.SX.sym("guess", 3)
    eta_expr = kinematics.forward_rigid_expression(fk_derived, theta_sym, guess_sym)
    fk = ca.Function("fk_rigid", [theta_sym, guess_sym, fk_params], [eta_expr])
    theta, theta_dot = theta_fn(x, physical)
    eta = fk(theta, d, physical)
    y = ca.vertcat(theta, theta_dot, gauge_readings(x[3:n_q], n), gauge_readings(x[n_q + 3:], n), x[0:3], eta,
                   x[0:3] - eta)

    def initial(core, t, x, u, p, d):  # at rest at the initial pose, straight links: eta = p
        pose0 = p[N_PARAMETERS:N_PARAMETERS + 3]
        return ca.vertcat(pose0, ca.SX.zeros(2 * n_q - 3)), pose0

    functions = make_functions("pm3_plant_", (t, x, u, p, d), xdot=plant.rhs(x, u, physical),
                               jac=plant.rhs_jacobian(x, u, physical)[0], y=y, d_next=eta, initial=initial,
                               output_derivatives=True)
    return FmuDefinition(
        identifier="plant", model_name=f"pm3rrr_{study.name}_plant",
        description=f"Flexible-link planar 3RRR manipulator ({plant_description(study.plant)}; study {study.name}): "
                    "joint torques in, motor "
                    "angles, curvatures, platform pose, rigid pose and elastic displacement out",
        parameters=parameters, inputs=inputs, outputs=outputs, states=states, memory=memory,
        functions=functions, max_substep_s=PLANT_MAX_SUBSTEP_S, stop_time_s=study.simulation.t_stop_s,
        step_size_s=PLANT_STEP_SIZE_S, tolerance=study.simulation.rtol,
    )
