"""One Lagrangian for every kinematic map (SPEC 2.2-2.3 and 3).

The plant, the rigid model and the controllers' model differ only in how the
generalised coordinates q place the bodies.  A :class:`BodyMap` states that
placement as CasADi expressions of q; :func:`lagrangian` turns it into the mass
matrix M(q), the velocity terms c(q, qdot), the stiffness and damping forces and
the torque input map, all by automatic differentiation of the body velocities:

    M = d^2 T / d qdot^2,   c = (d(dT/dqdot)/dq) qdot - dT/dq
                              = (d(M qdot)/dq) qdot - 1/2 d(qdot' M qdot)/dq  (T = 1/2 qdot' M qdot).

Bodies and their kinetic energies (SPEC 2.2):
  hub i            1/2 J_h theta_i'^2
  active link i    1/2 mu1 [theta'^2 (l1^3/3 + m^2 S2) + 2 theta' m' S1 + m'^2 S2]
  passive link i   (m2/6) (|B'|^2 + B'.C' + |C'|^2)      (uniform rigid bar)
  platform         1/2 m_p (x'^2 + y'^2) + 1/2 I_p phi'^2
Strain energy: 1/2 k_s sum m_i^2.

With n assumed modes per link (:mod:`~pm3rrr.study.model.modes`, w = sum_k psi_k a_ik) the active
link's energy becomes 1/2 mu1 [theta'^2 (l1^3/3 + a'S2 a - F_spin) + 2 theta' S1'a' + a''S2 a'] and
the strain energy 1/2 k_s sum a_ik^2.  With foreshortening each point s of the link sits at
(s - u(s), w(s)), u(s) = 1/2 int_0^s w'^2, which to second order in w adds
F_spin = 2 int s u ds = l1^5 a' spin a (centrifugal stiffening); the elbow's inward shift is in
the body map's elbows, and the geometric stiffness of the axial force follows from it through
M(q), c and dtheta/dq.  With one mode and no foreshortening every expression is the paper's.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import reduce
from operator import add

import casadi as ca

from .kinematics import platform_joints
from .modes import shape_integrals
from .parameters import DerivedPlant


@dataclass
class BodyMap:
    """Placement of the bodies as expressions of the coordinates ``q``."""

    q: ca.SX  # generalised coordinates
    theta: ca.SX  # (3,) motor angles [rad]
    curvature: ca.SX  # (3 n,) modal amplitudes [1/m], mode-major (n = 1: root curvatures; zeros if rigid)
    elbows: ca.SX  # (3, 2) elbow joints B_i [m]
    platform_pose: ca.SX  # (3,) platform pose (x, y, phi) [m, m, rad]
    modes_per_link: int = 1
    foreshortening: bool = False  # the links' second-order axial shortening (F_spin of the docstring)


@dataclass
class LinkShapes:
    """Shape integrals of the active links in SI, numbers or CasADi expressions of l1 (see
    :class:`~pm3rrr.study.model.modes.ShapeIntegrals`); mode 1 takes the derived plant's own psi values.

    tip_m2[k] = psi_k(l1); s1[k] = int s psi_k ds; s2[j][k] = int psi_j psi_k ds;
    shortening[j][k] = int psi_j' psi_k' ds; spin[j][k] = l1^5 x (dimensionless spin); damping[k]
    = 2 zeta_s sqrt(k_s mu1 S2_kk), the per-mode damping coefficient.  Exact zeros stay the number 0.
    """

    n_modes: int
    tip_m2: list
    s1: list
    s2: list
    shortening: list
    spin: list
    damping: list


def _scaled(value: float, factor):
    return 0 if value == 0.0 else value * factor


def link_shapes(d: DerivedPlant, n_modes: int) -> LinkShapes:
    """The shape integrals of ``n_modes`` assumed modes for the derived plant ``d``."""
    s, l1, n = shape_integrals(n_modes), d.l1_m, n_modes
    tip = [d.tip_shape_m2] + [_scaled(s.tip[k], l1**2) for k in range(1, n)]
    s1 = [d.shape_moment_s1] + [_scaled(s.s1[k], l1**4) for k in range(1, n)]
    s2 = [[d.shape_moment_s2 if j == k == 0 else _scaled(s.s2[j, k], l1**5) for k in range(n)] for j in range(n)]
    ratio = d.curvature_damping / d.shape_moment_s2**0.5  # 2 zeta sqrt(k_s mu1): c_k = ratio sqrt(S2_kk)
    damping = [d.curvature_damping] + [ratio * s2[k][k] ** 0.5 for k in range(1, n)]
    return LinkShapes(
        n,
        tip,
        s1,
        s2,
        [[_scaled(s.shortening[j, k], l1**3) for k in range(n)] for j in range(n)],
        [[_scaled(s.spin[j, k], l1**5) for k in range(n)] for j in range(n)],
        damping,
    )


def link_amplitudes(amplitudes, n_modes: int, leg: int) -> list:
    """(a_i1 .. a_in) of leg ``leg`` from the mode-major amplitude vector."""
    return [amplitudes[k * 3 + leg] for k in range(n_modes)]


def quadratic_form(matrix: list, a: list, b: list | None = None):
    """a' S b (b = a by default), skipping exact zeros; with one entry exactly ``a**2 * S`` as the paper."""
    if b is None:
        terms = [a[j] ** 2 * matrix[j][j] for j in range(len(a)) if not _is_zero(matrix[j][j])]
        terms += [
            2 * a[j] * a[k] * matrix[j][k]
            for j in range(len(a))
            for k in range(j + 1, len(a))
            if not _is_zero(matrix[j][k])
        ]
    else:
        terms = [a[j] * b[k] * matrix[j][k] for j in range(len(a)) for k in range(len(b)) if not _is_zero(matrix[j][k])]
    return reduce(add, terms) if terms else 0


def _is_zero(value) -> bool:
    return isinstance(value, (int, float)) and value == 0


def tip_offsets(d: DerivedPlant, amplitudes, n_modes: int, foreshortening: bool) -> tuple[list, list]:
    """Tip of each active link in its frame turning with theta_i: axial l1 - e_i (e_i = 1/2 int w'^2 ds
    with foreshortening, else 0) and lateral delta_i = sum_k psi_k(l1) a_ik [m]."""
    shapes = link_shapes(d, n_modes)
    axial, lateral = [], []
    for i in range(3):
        a = link_amplitudes(amplitudes, n_modes, i)
        lateral.append(reduce(add, [shapes.tip_m2[k] * a[k] for k in range(n_modes) if not _is_zero(shapes.tip_m2[k])]))
        axial.append(d.l1_m - 0.5 * quadratic_form(shapes.shortening, a) if foreshortening else d.l1_m)
    return axial, lateral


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
    n = body.modes_per_link
    shapes = link_shapes(d, n)
    l1, mu1, s1, s2 = d.l1_m, d.mass_per_length_kg_m, shapes.s1, shapes.s2
    m2 = d.passive_mass_kg

    kinetic = 0
    for i in range(3):
        th_d, a, a_d = theta_dot[i], link_amplitudes(curv, n, i), link_amplitudes(curv_dot, n, i)
        kinetic += 0.5 * d.hub_inertia_kg_m2 * th_d**2
        inertia = l1**3 / 3 + quadratic_form(s2, a)  # n = 1: l1^3/3 + m_i^2 S2 (paper)
        if body.foreshortening:
            inertia = inertia - quadratic_form(shapes.spin, a)
        coupling = reduce(add, [2 * th_d * a_d[k] * s1[k] for k in range(n)])
        kinetic += 0.5 * mu1 * (th_d**2 * inertia + coupling + quadratic_form(s2, a_d))
        b_dot = _rate(ca.transpose(body.elbows[i, :]), q, qdot)
        c_dot = _rate(ca.transpose(joints[i, :]), q, qdot)
        kinetic += (m2 / 6) * (ca.dot(b_dot, b_dot) + ca.dot(b_dot, c_dot) + ca.dot(c_dot, c_dot))
    pose_dot = _rate(body.platform_pose, q, qdot)
    kinetic += 0.5 * d.platform_mass_kg * (pose_dot[0] ** 2 + pose_dot[1] ** 2)
    kinetic += 0.5 * d.platform_inertia_kg_m2 * pose_dot[2] ** 2

    potential = 0.5 * d.link_stiffness_nm3 * ca.sumsqr(curv)

    mass, _ = ca.hessian(kinetic, qdot)
    # c from T itself (T is quadratic in qdot, so dT/dqdot = M qdot and dT/dq = 1/2 d(qdot' M qdot)/dq):
    # differentiating M's expression again would make c five times larger, and its derivatives too
    velocity_terms = ca.jtimes(ca.gradient(kinetic, qdot), q, qdot) - ca.gradient(kinetic, q)

    jac_theta = ca.jacobian(body.theta, q)
    jac_curv = ca.jacobian(curv, q)
    coefficients = d.curvature_damping if n == 1 else ca.vertcat(*[c for c in shapes.damping for _ in range(3)])
    damping = -ca.transpose(jac_curv) @ (coefficients * curv_dot)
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
