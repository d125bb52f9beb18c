"""The plant: the rigid-flexible 3RRR in q = (p, m) (SPEC 2.1-2.4), and its rigid twin.

State x = (q, qdot) with q = (x, y, phi, m1, m2, m3): 12 entries [m, m, rad, 1/m ...].
Input tau = joint torques at the reducer outputs [N m].

:class:`PlantModel` holds CasADi functions built once per parameter set; the
engine, the tests and the FMU generator all call the same ones.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .kinematics import Kinematics, leg_geometry
from .lagrangian import BodyMap, LagrangianTerms, lagrangian
from .parameters import DerivedPlant, PlantParameters

STATE_NAMES = (
    "x_m", "y_m", "phi_rad", "m1_per_m", "m2_per_m", "m3_per_m",
    "xdot_m_s", "ydot_m_s", "phidot_rad_s", "m1dot_per_m_s", "m2dot_per_m_s", "m3dot_per_m_s",
)


def plant_body_map(d: DerivedPlant, q: ca.SX) -> BodyMap:
    """Exact map q = (p, m) -> bodies: the platform sits at p, the legs bend by m."""
    legs = leg_geometry(d, q[0:3], q[3:6])
    return BodyMap(q=q, theta=legs.theta, curvature=q[3:6], elbows=legs.elbows, platform_pose=q[0:3])


def rigid_body_map(d: DerivedPlant, q: ca.SX) -> BodyMap:
    """Rigid map q = eta -> bodies (m = 0): the reference rigid model."""
    legs = leg_geometry(d, q[0:3], ca.SX.zeros(3))
    return BodyMap(q=q, theta=legs.theta, curvature=ca.SX.zeros(3), elbows=legs.elbows, platform_pose=q[0:3])


@dataclass
class MechanicalModel:
    """CasADi functions of one body map: dynamics, Jacobian, energy, mass matrix."""

    derived: DerivedPlant
    terms: LagrangianTerms
    n_q: int
    rhs: ca.Function = field(init=False)  # (x, tau) -> xdot
    rhs_jacobian: ca.Function = field(init=False)  # (x, tau) -> d xdot / d x
    mass_matrix: ca.Function = field(init=False)  # q -> M
    energy: ca.Function = field(init=False)  # x -> (T, U)
    motor: ca.Function = field(init=False)  # x -> (theta, theta_dot)
    input_matrix: ca.Function = field(init=False)  # q -> (dtheta/dq)^T

    def __post_init__(self) -> None:
        t = self.terms
        x = ca.vertcat(t.q, t.qdot)
        xdot = ca.vertcat(t.qdot, t.generalised_acceleration())
        self.state = x
        self.xdot = xdot
        self.rhs = ca.Function("plant_rhs", [x, t.tau], [xdot], ["x", "tau"], ["xdot"])
        self.rhs_jacobian = ca.Function(
            "plant_rhs_jac", [x, t.tau], [ca.jacobian(xdot, x), ca.jacobian(xdot, t.tau)],
            ["x", "tau"], ["dxdot_dx", "dxdot_dtau"],
        )
        self.mass_matrix = ca.Function("mass_matrix", [t.q], [t.mass_matrix])
        self.energy = ca.Function("energy", [x], [t.kinetic_energy, t.potential_energy])
        self.motor = ca.Function("motor", [x], [t.theta, t.theta_dot])
        self.input_matrix = ca.Function("input_matrix", [t.q], [t.input_matrix])

    def derivative(self, x, tau) -> np.ndarray:
        return np.array(self.rhs(x, tau)).ravel()

    def jacobian(self, x, tau) -> np.ndarray:
        return np.array(self.rhs_jacobian(x, tau)[0])

    def total_energy(self, x) -> float:
        kin, pot = self.energy(x)
        return float(kin) + float(pot)


class PlantModel(MechanicalModel):
    """The flexible plant (12 states)."""

    def __init__(self, params: PlantParameters | DerivedPlant, condition_limit: float | None = None):
        derived = params if isinstance(params, DerivedPlant) else params.derived()
        q = ca.SX.sym("q", 6)
        super().__init__(derived, lagrangian(derived, plant_body_map(derived, q)), 6)
        kwargs = {} if condition_limit is None else {"condition_limit": condition_limit}
        self.kinematics = Kinematics(derived, **kwargs)

    def rest_state(self, pose) -> np.ndarray:
        """At rest at ``pose`` with straight links (SPEC 2.3 initial state)."""
        self.kinematics.check_pose(pose)
        return np.concatenate([np.asarray(pose, float), np.zeros(9)])

    def sensors(self, x) -> dict[str, np.ndarray]:
        """What the controllers see (SPEC 2.5): theta, theta_dot [rad, rad/s], m [1/m]."""
        theta, theta_dot = self.motor(x)
        return {"theta_rad": np.array(theta).ravel(), "theta_dot_rad_s": np.array(theta_dot).ravel(),
                "curvature_per_m": np.asarray(x)[3:6].copy()}

    def ground_truth(self, x, tau, eta_guess=None) -> dict[str, np.ndarray | float]:
        """Plant outputs of SPEC 2.4 at one state."""
        x = np.asarray(x, float)
        tau = np.asarray(tau, float)
        s = self.sensors(x)
        pose = x[0:3]
        eta = self.kinematics.forward_rigid(s["theta_rad"], pose if eta_guess is None else eta_guess)
        kin, pot = self.energy(x)
        d = self.derived
        return {
            "pose": pose,
            "theta_rad": s["theta_rad"],
            "theta_dot_rad_s": s["theta_dot_rad_s"],
            "curvature_per_m": x[3:6],
            "curvature_rate_per_m_s": x[9:12],
            "rigid_pose": eta,
            "elastic_displacement": pose - eta,
            "tip_deflection_m": d.tip_shape_m2 * x[3:6],
            "gauge_strain": x[3:6] * d.params.section_thickness_m / 2,
            "kinetic_energy_j": float(kin),
            "potential_energy_j": float(pot),
            "power_w": float(tau @ s["theta_dot_rad_s"]),
        }


class RigidModel(MechanicalModel):
    """Rigid links (6 states: eta, eta_dot); the limit k_s -> infinity of the plant."""

    def __init__(self, params: PlantParameters | DerivedPlant):
        derived = params if isinstance(params, DerivedPlant) else params.derived()
        q = ca.SX.sym("eta", 3)
        super().__init__(derived, lagrangian(derived, rigid_body_map(derived, q)), 3)
