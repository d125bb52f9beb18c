"""The plant: the rigid-flexible 3RRR in q = (p, m) (SPEC 2.1-2.4), and its rigid twin.

State x = (q, qdot) with q = (x, y, phi, m1, m2, m3): 12 entries [m, m, rad, 1/m ...].
Input tau = joint torques at the reducer outputs [N m].

:class:`PlantModel` holds CasADi functions built once per parameter set; the
engine, the tests and the FMU generator all call the same ones.
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from pm3rrr.study.systems.cache import cached_parts
from pm3rrr.study.systems.system import (
    BoundSystem,
    InitialRule,
    Port,
    Signal,
    System,
    make_system_functions,
    pose_port,
    vector_port,
)

from .kinematics import Kinematics, forward_rigid_expression, leg_geometry, leg_geometry_at_tips
from .lagrangian import BodyMap, lagrangian, tip_offsets
from .modes import gauge_weights
from .parameters import (
    N_PARAMETERS,
    DerivedPlant,
    PlantParameters,
    plant_parameter_signals,
    tuple_signals,
)
from .workspace import POSE_UNITS, Pose

STATE_NAMES = (
    "x_m",
    "y_m",
    "phi_rad",
    "m1_per_m",
    "m2_per_m",
    "m3_per_m",
    "xdot_m_s",
    "ydot_m_s",
    "phidot_rad_s",
    "m1dot_per_m_s",
    "m2dot_per_m_s",
    "m3dot_per_m_s",
)
_POSE_STATES = (
    ("x_m", "m", "platform x", 1e-3),
    ("y_m", "m", "platform y", 1e-3),
    ("phi_rad", "rad", "platform rotation phi", 1e-3),
)
_POSE_RATES = (
    ("xdot_m_s", "m/s", "platform x rate", 1.0),
    ("ydot_m_s", "m/s", "platform y rate", 1.0),
    ("phidot_rad_s", "rad/s", "platform rotation rate", 1.0),
)
#: typical sizes of the modal amplitudes and their rates by mode: the first carries the quasi-static
#: bending (~0.1 1/m); the higher ones are an order smaller
_TYPICAL_AMPLITUDE, _TYPICAL_RATE = (0.1, 0.01), (10.0, 10.0)


def plant_states(modes_per_link: int = 1) -> tuple[Signal, ...]:
    """The plant's states q = (p, a) and qdot with units and typical sizes (atol_i = atol_scale *
    typical_i, SPEC 8; FMU nominals).  a is mode-major: a_11, a_21, a_31 (named m1..m3, the root
    curvatures of the paper when there is one mode), then a_12, a_22, a_32 (m1_2, ...) and so on."""
    amplitudes, rates = [], []
    for k in range(1, modes_per_link + 1):
        for i in range(1, 4):
            tag = f"m{i}" if k == 1 else f"m{i}_{k}"
            what = (
                f"root curvature of active link {i}"
                if modes_per_link == 1
                else f"amplitude of assumed mode {k} of active link {i}"
            )
            size = _TYPICAL_AMPLITUDE[min(k, 2) - 1], _TYPICAL_RATE[min(k, 2) - 1]
            amplitudes.append((f"{tag}_per_m", "1/m", what, size[0]))
            rates.append(
                (
                    f"{tag}dot_per_m_s",
                    "1/(m.s)",
                    f"curvature rate of link {i}" if modes_per_link == 1 else f"rate of {what}",
                    size[1],
                )
            )
    return tuple(Signal(*row) for row in (*_POSE_STATES, *amplitudes, *_POSE_RATES, *rates))


PLANT_STATES = plant_states(1)
assert tuple(s.name for s in PLANT_STATES) == STATE_NAMES
PLANT_INPUTS = (vector_port("tau", "N.m", "joint torque of leg {i} at the reducer output"),)
PLANT_OUTPUTS = (
    vector_port("theta", "rad", "motor angle of leg {i}"),
    vector_port("theta_dot", "rad/s", "motor rate of leg {i}"),
    vector_port("m", "1/m", "strain gauge of active link {i}: curvature at the gauge as the one-mode root curvature"),
    vector_port("m_dot", "1/(m.s)", "rate of the strain gauge reading of active link {i}"),
    pose_port("pose", "platform pose p"),
    pose_port("rigid_pose", "rigid pose eta = FK_rigid(theta) (Newton started at p)"),
    pose_port("elastic", "elastic displacement p - eta"),
    Port(
        "energy",
        (Signal("kinetic_energy_j", "J", "kinetic energy T"), Signal("potential_energy_j", "J", "strain energy U")),
    ),
)
#: the plant's start: at rest at this pose with straight links (SPEC 2.3)
INITIAL_POSE_NAMES = ("initial_x_m", "initial_y_m", "initial_phi_rad")


def plant_parameters() -> tuple[Signal, ...]:
    """The plant system's parameters: the physical vector (:data:`~.parameters.VECTOR_FIELDS`), then
    the initial pose (at rest, straight links)."""
    return plant_parameter_signals() + tuple_signals(
        Pose, list(INITIAL_POSE_NAMES), POSE_UNITS, "initial platform pose (at rest, straight links)"
    )


def rest_state(pose, modes_per_link: int = 1) -> np.ndarray:
    """The plant state at rest at ``pose`` [m, m, rad] with straight links (SPEC 2.3)."""
    return np.concatenate([np.asarray(pose, float), np.zeros(3 + 6 * modes_per_link)])


def plant_body_map(d: DerivedPlant, q: ca.SX, modes_per_link: int = 1, foreshortening: bool = False) -> BodyMap:
    """Exact map q = (p, a) -> bodies: the platform sits at p, the legs bend by the modal amplitudes a
    (mode-major); with foreshortening the elbows move inward by 1/2 int w'^2 ds along each link."""
    amplitudes = q[3:]
    if modes_per_link == 1 and not foreshortening:
        legs = leg_geometry(d, q[0:3], amplitudes)  # the paper's plant, expression for expression
    else:
        legs = leg_geometry_at_tips(d, q[0:3], *tip_offsets(d, amplitudes, modes_per_link, foreshortening))
    return BodyMap(
        q=q,
        theta=legs.theta,
        curvature=amplitudes,
        elbows=legs.elbows,
        platform_pose=q[0:3],
        modes_per_link=modes_per_link,
        foreshortening=foreshortening,
    )


def gauge_readings(amplitudes, modes_per_link: int):
    """What the three strain gauges give as the one-mode coordinate the controllers expect: the
    curvature at the gauge over psi''(s_g) (:func:`~pm3rrr.study.model.modes.gauge_weights`), from the
    mode-major amplitudes (or their rates); with one mode the amplitudes themselves."""
    if modes_per_link == 1:
        return amplitudes[0:3]
    weights = gauge_weights(modes_per_link)
    return sum(weights[k] * amplitudes[3 * k : 3 * k + 3] for k in range(modes_per_link))


def rigid_body_map(d: DerivedPlant, q: ca.SX) -> BodyMap:
    """Rigid map q = eta -> bodies (m = 0): the reference rigid model."""
    legs = leg_geometry(d, q[0:3], ca.SX.zeros(3))
    return BodyMap(q=q, theta=legs.theta, curvature=ca.SX.zeros(3), elbows=legs.elbows, platform_pose=q[0:3])


def symbolic_parameters() -> tuple[ca.SX, DerivedPlant]:
    """A symbolic parameter vector and the derived plant built from it (for functions of the parameters)."""
    vector = ca.SX.sym("params", N_PARAMETERS)
    return vector, DerivedPlant.from_vector([vector[k] for k in range(N_PARAMETERS)])


class MechanicalModel:
    """CasADi functions of one body map: dynamics, Jacobian, energy, mass matrix.

    With ``parameter_input`` the functions take the plant parameter vector as a last
    input ``params`` (for FMUs); otherwise the parameters are folded in as
    constants.  The numeric helpers (``derivative``, ``jacobian`` ...) supply the
    vector themselves, so callers never see the difference.
    """

    def __init__(self, params: PlantParameters, body_map, n_q: int, parameter_input: bool = False):
        self.params = params
        self.derived = params.derived()  # numeric, for checks and reports
        self.parameter_input = parameter_input
        self.n_q = n_q
        if parameter_input:
            self.param_symbols, model_derived = symbolic_parameters()
            extra, self._extra_values = [self.param_symbols], [params.to_vector()]
        else:
            model_derived, extra, self._extra_values = self.derived, [], []
        q = ca.SX.sym("q", n_q)
        t = lagrangian(model_derived, body_map(model_derived, q))
        self.terms = t
        x = ca.vertcat(t.q, t.qdot)
        xdot = ca.vertcat(t.qdot, t.generalised_acceleration())
        self.state, self.xdot = x, xdot
        names = ["params"] if parameter_input else []
        self.rhs = ca.Function("plant_rhs", [x, t.tau, *extra], [xdot], ["x", "tau", *names], ["xdot"])
        self.rhs_jacobian = ca.Function(
            "plant_rhs_jac",
            [x, t.tau, *extra],
            [ca.jacobian(xdot, x), ca.jacobian(xdot, t.tau)],
            ["x", "tau", *names],
            ["dxdot_dx", "dxdot_dtau"],
        )
        self._mass = ca.Function("mass_matrix", [t.q, *extra], [t.mass_matrix])
        #: (x[, params]) -> (T, U) [J] and (x[, params]) -> (theta, theta_dot) [rad, rad/s]
        self.energy_function = ca.Function("energy", [x, *extra], [t.kinetic_energy, t.potential_energy])
        self.motor_function = ca.Function("motor", [x, *extra], [t.theta, t.theta_dot])
        self.parameter_values = self._extra_values
        self._input = ca.Function("input_matrix", [t.q, *extra], [t.input_matrix])

    def work_system(self) -> System:
        """The model driven by joint torques, with the motors' work W as one more state:
        x = (q, qdot, W) with W' = tau . theta_dot [J]; outputs theta_dot and the energies T, U.

        Its parameters are the model's (none when constant-folded); used by the open-loop
        simulator, whose energy-balance checks read W."""
        t_, n = self.terms, self.state.shape[0]
        p = self.param_symbols if self.parameter_input else ca.SX.sym("p", 0)
        t, w, u, d = ca.SX.sym("t"), ca.SX.sym("work_j"), t_.tau, ca.SX.sym("d", 0)
        x = ca.vertcat(self.state, w)
        xdot = ca.vertcat(self.xdot, ca.dot(t_.tau, t_.theta_dot))
        y = ca.vertcat(t_.theta_dot, t_.kinetic_energy, t_.potential_energy)
        states = tuple(Signal(f"q{k}") for k in range(n)) + (Signal("work_j", "J", "motor work"),)
        outputs = (
            vector_port("theta_dot", "rad/s", "motor rate of leg {i}"),
            Port("energy", (Signal("kinetic_energy_j", "J"), Signal("potential_energy_j", "J"))),
        )
        functions = make_system_functions(f"{type(self).__name__.lower()}_work", (t, x, u, p, d), xdot, y)
        return System(
            f"{type(self).__name__.lower()}_work",
            states,
            PLANT_INPUTS,
            outputs,
            plant_parameter_signals() if self.parameter_input else (),
            {
                "model": type(self).__name__,
                "parameter_input": self.parameter_input,
                "n_q": self.n_q,
                "foreshortening": self.params.foreshortening,  # the structure, not only the numbers
                "constants": [] if self.parameter_input else self.params.to_vector().tolist(),
            },
            lambda: functions,
        )

    # numeric helpers -------------------------------------------------------
    def derivative(self, x, tau) -> np.ndarray:
        return np.array(self.rhs(x, tau, *self._extra_values)).ravel()

    def jacobian(self, x, tau) -> np.ndarray:
        return np.array(self.rhs_jacobian(x, tau, *self._extra_values)[0])

    def mass_matrix(self, q) -> np.ndarray:
        return np.array(self._mass(q, *self._extra_values))

    def input_matrix(self, q) -> np.ndarray:
        """(dtheta/dq)^T: joint torques to generalised forces."""
        return np.array(self._input(q, *self._extra_values))

    def energy(self, x) -> tuple[float, float]:
        """Kinetic and strain energy [J]."""
        kin, pot = self.energy_function(x, *self._extra_values)
        return float(kin), float(pot)

    def total_energy(self, x) -> float:
        return sum(self.energy(x))

    def motor(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Motor angles [rad] and rates [rad/s]."""
        theta, theta_dot = self.motor_function(x, *self._extra_values)
        return np.array(theta).ravel(), np.array(theta_dot).ravel()


class PlantModel(MechanicalModel):
    """The flexible plant: 6 + 6 n states for n = ``params.modes_per_link`` (12 for the paper's)."""

    def __init__(self, params: PlantParameters, condition_limit: float | None = None, parameter_input: bool = False):
        self.modes_per_link, self.foreshortening = params.modes_per_link, params.foreshortening
        n, fs = self.modes_per_link, self.foreshortening
        super().__init__(params, lambda d, q: plant_body_map(d, q, n, fs), 3 + 3 * n, parameter_input)
        kwargs = {} if condition_limit is None else {"condition_limit": condition_limit}
        self.kinematics = Kinematics(self.derived, **kwargs)

    @property
    def n_elastic(self) -> int:
        """Number of elastic coordinates (3 per assumed mode)."""
        return 3 * self.modes_per_link

    def rest_state(self, pose) -> np.ndarray:
        """At rest at ``pose`` with straight links (SPEC 2.3 initial state), after a pose check."""
        self.kinematics.check_pose(pose)
        return rest_state(pose, self.modes_per_link)


class RigidModel(MechanicalModel):
    """Rigid links (6 states: eta, eta_dot); the limit k_s -> infinity of the plant."""

    def __init__(self, params: PlantParameters, parameter_input: bool = False):
        super().__init__(params, rigid_body_map, 3, parameter_input)


def plant_structure(params: PlantParameters) -> dict:
    """The structure key of a plant (what its functions depend on besides the parameter vector)."""
    key = {"modes": params.modes_per_link}
    if params.foreshortening:
        key["foreshortening"] = True
    return key


def plant_description(params: PlantParameters) -> str:
    n = params.modes_per_link
    return f"flexible, {n} mode{'s' if n > 1 else ''}" + (", foreshortening" if params.foreshortening else "")


@cache
def _plant_functions(modes_per_link: int = 1, foreshortening: bool = False) -> dict[str, ca.Function]:
    """The plant system's SX functions (dynamics, outputs), from the disk cache when there."""
    structure = PlantParameters(modes_per_link=modes_per_link, foreshortening=foreshortening)
    return cached_parts("plant_parts", plant_structure(structure), lambda: _build_plant_functions(structure))


def _build_plant_functions(structure: PlantParameters) -> dict[str, ca.Function]:
    model = PlantModel(structure, parameter_input=True)
    n, n_x = structure.modes_per_link, 2 * model.n_q
    n_p = N_PARAMETERS + len(INITIAL_POSE_NAMES)
    t, x, u, p, d = ca.SX.sym("t"), ca.SX.sym("x", n_x), ca.SX.sym("u", 3), ca.SX.sym("p", n_p), ca.SX.sym("d", 0)
    physical = p[:N_PARAMETERS]
    theta, theta_dot = model.motor_function(x, physical)
    kin, pot = model.energy_function(x, physical)
    derived = DerivedPlant.from_vector([physical[k] for k in range(N_PARAMETERS)])
    eta = forward_rigid_expression(derived, theta, x[0:3])  # Newton from p: within mm of the answer
    gauges = gauge_readings(x[3 : model.n_q], n), gauge_readings(x[model.n_q + 3 :], n)
    y = ca.vertcat(theta, theta_dot, *gauges, x[0:3], eta, x[0:3] - eta, kin, pot)
    return make_system_functions("plant", (t, x, u, p, d), model.rhs(x, u, physical), y, feedthrough=False)


def plant_system(params: PlantParameters, initial_pose=None) -> BoundSystem:
    """The flexible plant as a system (SPEC 2): joint torques in, sensors and ground truth out; its
    structure (modes per link, foreshortening) from ``params``; at rest at ``initial_pose`` [m, m,
    rad] (default: the home pose) with straight links at the start."""
    n, fs = params.modes_per_link, params.foreshortening
    states = plant_states(n)

    def start(t, p, evaluate):  # at rest at the initial pose, straight links (SPEC 2.3)
        pose = p[N_PARAMETERS : N_PARAMETERS + len(INITIAL_POSE_NAMES)]
        return ca.vertcat(pose, type(pose).zeros(len(states) - 3)), type(pose).zeros(0)

    system = System(
        "plant",
        states,
        PLANT_INPUTS,
        PLANT_OUTPUTS,
        plant_parameters(),
        {"plant": plant_description(params)},
        lambda: _plant_functions(n, fs),
        feedthrough=False,
        initial=InitialRule(start, reads_outputs=False),
    )
    pose = params.derived().home_pose if initial_pose is None else np.asarray(initial_pose, float)
    return BoundSystem(system, np.concatenate([params.to_vector(), pose]))
