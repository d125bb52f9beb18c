"""The controllers' model in the paper's coordinates (eta, m) (SPEC section 3).

Kinematic map, used only by the controllers:
  theta = IK_rigid(eta)               (so the torque enters as [J_ptheta' tau; 0])
  B_i   = A_i + R(theta_i) (l1, phi_l m_i)
  r     = eta + J_ptheta^-1 phi_l m / l1     (first-order platform pose, paper eq. 24)
with J_ptheta = dtheta/deta.  The same :func:`lagrangian` as the plant turns it
into M_c = [[M11, M12], [M12', M22]], f = (f1, f2) and J = M_c^-1.

Subscript 0 means m = 0, mdot = 0.  The paper's epsilon^2 coefficients
(eqs. 7-8) are defined as derivatives (SPEC 3):
  (f1)20 h / 2 = df1/dm|0 h,   (f1)21 hdot / 2 = df1/dmdot|0 hdot,
  (f2)21 hdot / 2 = df2/dmdot|0 hdot,   (J22)2/2 v = (dJ22/dm|0 . h10) v.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .kinematics import elbows_from_motors, leg_geometry
from .lagrangian import BodyMap, LagrangianTerms, lagrangian
from .parameters import DerivedPlant, PlantParameters
from .plant import symbolic_parameters


def controller_body_map(d: DerivedPlant, q: ca.SX) -> BodyMap:
    """The map (eta, m) -> bodies of SPEC 3."""
    eta, curv = q[0:3], q[3:6]
    theta = leg_geometry(d, eta, ca.SX.zeros(3)).theta
    jac = ca.jacobian(theta, eta)
    pose = eta + ca.solve(jac, d.tip_shape_m2 * curv / d.l1_m)
    return BodyMap(q=q, theta=theta, curvature=curv, elbows=elbows_from_motors(d, theta, curv), platform_pose=pose)


def _inverse_blocks(m11, m12, m22):
    """Blocks of J = M^-1 by the Schur complement (keeps the expressions small)."""
    m11_inv_m12 = ca.solve(m11, m12)
    j22 = ca.inv(m22 - ca.transpose(m12) @ m11_inv_m12)
    j12 = -m11_inv_m12 @ j22
    j11 = ca.inv(m11) + m11_inv_m12 @ j22 @ ca.transpose(m11_inv_m12)
    return j11, j12, j22


@dataclass
class Order0Terms:
    """SX expressions of the controllers' model at m = 0, mdot = 0, for given eta, eta_dot."""

    m11: ca.SX
    m12: ca.SX
    m22: ca.SX
    j11: ca.SX
    j12: ca.SX
    j22: ca.SX
    f1: ca.SX
    f2: ca.SX
    df1_dm: ca.SX  # 3x3
    df1_dmdot: ca.SX  # 3x3
    df2_dmdot: ca.SX  # 3x3
    jac_theta_eta: ca.SX  # J_ptheta = dtheta/deta
    jac_eta_theta: ca.SX  # J_ptheta^-1


class ControllerModel:
    """CasADi functions of the controllers' model of one (possibly mismatched) plant.

    With ``tunable`` every function takes the plant parameter vector as a last
    input (see :class:`~pm3rrr.study.plant.MechanicalModel`); :meth:`order0` and
    :meth:`dj22_dm_along` then need it as ``params``.
    """

    def __init__(self, params: PlantParameters, tunable: bool = False):
        if tunable:
            psym, d = symbolic_parameters()
            extra, self._extra = [psym], [params.to_vector()]
        else:
            d, extra, self._extra = params.derived(), [], []
        self.tunable = tunable
        self.derived = d  # numeric, or symbolic when tunable
        q = ca.SX.sym("q", 6)
        body = controller_body_map(d, q)
        terms: LagrangianTerms = lagrangian(d, body)
        self.terms = terms
        eta, curv = q[0:3], q[3:6]
        eta_dot, curv_dot = terms.qdot[0:3], terms.qdot[3:6]
        mass = terms.mass_matrix
        m11, m12, m22 = mass[0:3, 0:3], mass[0:3, 3:6], mass[3:6, 3:6]
        f1, f2 = terms.velocity_terms[0:3], terms.velocity_terms[3:6]
        j11, j12, j22 = _inverse_blocks(m11, m12, m22)
        jac = ca.jacobian(terms.theta, eta)

        full_inputs = [eta, curv, eta_dot, curv_dot, *extra]
        self.blocks = ca.Function(
            "ctrl_blocks", full_inputs, [m11, m12, m22, f1, f2, j11, j12, j22],
            ["eta", "m", "eta_dot", "m_dot", *(["params"] if tunable else [])], ["M11", "M12", "M22", "f1", "f2", "J11", "J12", "J22"],
        )
        self.pose_map = ca.Function("ctrl_pose_map", [eta, curv, *extra], [body.platform_pose])

        zero = ca.DM.zeros(3)
        at0 = lambda e: ca.substitute(e, ca.vertcat(curv, curv_dot), ca.vertcat(zero, zero))  # noqa: E731
        outs = [
            m11, m12, m22, j11, j12, j22, f1, f2,
            ca.jacobian(f1, curv), ca.jacobian(f1, curv_dot), ca.jacobian(f2, curv_dot),
            jac, ca.inv(jac),
        ]
        self._order0 = ca.Function("ctrl_order0", [eta, eta_dot, *extra], [at0(o) for o in outs])
        h = ca.SX.sym("h", 3)
        dj22 = ca.reshape(ca.jtimes(ca.vec(j22), curv, h), 3, 3)
        self._dj22 = ca.Function("ctrl_dj22_dm", [eta, h, *extra], [at0(dj22)])

    def _params(self, params):
        return ([self._extra[0] if params is None else params]) if self.tunable else []

    def order0(self, eta, eta_dot, params=None) -> Order0Terms:
        """Order-0 terms; arguments may be numbers or CasADi expressions."""
        return Order0Terms(*self._order0(eta, eta_dot, *self._params(params)))

    def dj22_dm_along(self, eta, h, params=None):
        """(dJ22/dm|0 . h) at eta (3x3)."""
        return self._dj22(eta, h, *self._params(params))

    def first_order_pose(self, eta, curvature, params=None):
        """r = eta + J_ptheta^-1 phi_l m / l1 (paper eq. 24)."""
        return self.pose_map(eta, curvature, *self._params(params))

    def block_values(self, eta, curvature, eta_dot, curvature_rate, params=None):
        """M11, M12, M22, f1, f2, J11, J12, J22 at a general state."""
        return self.blocks(eta, curvature, eta_dot, curvature_rate, *self._params(params))
