"""One Lagrangian for every kinematic map (SPEC 2.2-2.3 and 3).

The plant, the rigid model and the controllers' model differ only in how the
generalised coordinates q place the bodies.  A :class:`BodyMap` states that
placement as CasADi expressions of q; :func:`lagrangian` turns it into the mass
matrix M(q), the velocity terms c(q, qdot), the stiffness and damping forces and
the torque input map, all by automatic differentiation of the body velocities:

    M = d^2 T / d qdot^2,   c = (d(M qdot)/dq) qdot - 1/2 d(qdot' M qdot)/dq.

Bodies and their kinetic energies (SPEC 2.2):
  hub i            1/2 J_h theta_i'^2
  active link i    1/2 mu1 [theta'^2 (l1^3/3 + m^2 S2) + 2 theta' m' S1 + m'^2 S2]
  passive link i   (m2/6) (|B'|^2 + B'.C' + |C'|^2)      (uniform rigid bar)
  platform         1/2 m_p (x'^2 + y'^2) + 1/2 I_p phi'^2
Strain energy: 1/2 k_s sum m_i^2.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .kinematics import platform_joints
from .parameters import DerivedPlant


@dataclass
class BodyMap:
    """Placement of the bodies as expressions of the coordinates ``q``."""

    q: ca.SX  # generalised coordinates
    theta: ca.SX  # (3,) motor angles [rad]
    curvature: ca.SX  # (3,) root curvatures [1/m] (zeros in a rigid map)
    elbows: ca.SX  # (3, 2) elbow joints B_i [m]
    platform_pose: ca.SX  # (3,) platform pose (x, y, phi) [m, m, rad]


@dataclass
class LagrangianTerms:
    """Symbolic terms of M(q) qddot + c + dU/dq = B(q) tau + damping."""

    q: ca.SX
    qdot: ca.SX
    tau: ca.SX
    mass_matrix: ca.SX
    velocity_terms: ca.SX  # c(q, qdot): Coriolis and centrifugal
    stiffness_force: ca.SX  # dU/dq
    damping_force: ca.SX  # generalised damping (enters with + on the right side)
    input_matrix: ca.SX  # (dtheta/dq)^T, maps joint torques to generalised forces
    kinetic_energy: ca.SX
    potential_energy: ca.SX
    theta: ca.SX
    theta_dot: ca.SX

    def generalised_acceleration(self) -> ca.SX:
        """qddot = M^-1 (B tau - c - dU/dq + damping)."""
        rhs = self.input_matrix @ self.tau - self.velocity_terms - self.stiffness_force + self.damping_force
        return ca.solve(self.mass_matrix, rhs)


def _rate(expr: ca.SX, q: ca.SX, qdot: ca.SX) -> ca.SX:
    """Total time derivative of expr(q) along qdot."""
    return ca.jtimes(expr, q, qdot)


def lagrangian(d: DerivedPlant, body: BodyMap) -> LagrangianTerms:
    """Mass matrix, velocity terms, forces of a body map (see module docstring)."""
    q = body.q
    n = q.shape[0]
    qdot = ca.SX.sym("qdot", n)
    tau = ca.SX.sym("tau", 3)

    theta_dot = _rate(body.theta, q, qdot)
    curv = body.curvature
    curv_dot = _rate(curv, q, qdot)
    joints = platform_joints(d, body.platform_pose)
    l1, mu1, s1, s2 = d.l1_m, d.mass_per_length_kg_m, d.shape_moment_s1, d.shape_moment_s2
    m2 = d.passive_mass_kg

    kinetic = 0
    for i in range(3):
        th_d, m_i, m_d = theta_dot[i], curv[i], curv_dot[i]
        kinetic += 0.5 * d.hub_inertia_kg_m2 * th_d**2
        kinetic += 0.5 * mu1 * (th_d**2 * (l1**3 / 3 + m_i**2 * s2) + 2 * th_d * m_d * s1 + m_d**2 * s2)
        b_dot = _rate(ca.transpose(body.elbows[i, :]), q, qdot)
        c_dot = _rate(ca.transpose(joints[i, :]), q, qdot)
        kinetic += (m2 / 6) * (ca.dot(b_dot, b_dot) + ca.dot(b_dot, c_dot) + ca.dot(c_dot, c_dot))
    pose_dot = _rate(body.platform_pose, q, qdot)
    kinetic += 0.5 * d.platform_mass_kg * (pose_dot[0] ** 2 + pose_dot[1] ** 2)
    kinetic += 0.5 * d.platform_inertia_kg_m2 * pose_dot[2] ** 2

    potential = 0.5 * d.link_stiffness_nm3 * ca.sumsqr(curv)

    mass, _ = ca.hessian(kinetic, qdot)
    momentum = mass @ qdot
    velocity_terms = ca.jtimes(momentum, q, qdot) - 0.5 * ca.gradient(ca.dot(qdot, momentum), q)

    jac_theta = ca.jacobian(body.theta, q)
    jac_curv = ca.jacobian(curv, q)
    damping = -ca.transpose(jac_curv) @ (d.curvature_damping * curv_dot)
    damping -= ca.transpose(jac_theta) @ (d.joint_friction_nm_s_per_rad * theta_dot)

    return LagrangianTerms(
        q=q,
        qdot=qdot,
        tau=tau,
        mass_matrix=mass,
        velocity_terms=velocity_terms,
        stiffness_force=ca.gradient(potential, q),
        damping_force=damping,
        input_matrix=ca.transpose(jac_theta),
        kinetic_energy=kinetic,
        potential_energy=potential,
        theta=body.theta,
        theta_dot=theta_dot,
    )
