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
from functools import cached_property

import casadi as ca
import numpy as np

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
    """The controllers' model at m = 0, mdot = 0, for given eta, eta_dot (numbers or CasADi)."""

    m11: object
    m12: object
    m22: object
    j11: object
    j12: object
    j22: object
    f1: object
    f2: object
    jac_theta_eta: object  # J_ptheta = dtheta/deta
    jac_eta_theta: object  # J_ptheta^-1


@dataclass
class FirstOrderTerms:
    """The epsilon^2 coefficients of eqs. 7-8 (SPEC 3) as products with the manifold h and a rate v.

    df1 = df1/dm|0 h + df1/dmdot|0 v,  df2 = df2/dmdot|0 v,  dj22 = dJ22/dm|0 . h (3x3).
    Directional derivatives (one forward sweep each) keep the expressions far smaller than the
    full 3x3 Jacobians.
    """

    df1: object
    df2: object
    dj22: object


class ControllerModel:
    """CasADi functions of the controllers' model of one (possibly mismatched) plant.

    With ``parameter_input`` every function takes the plant parameter vector as a last
    input (see :class:`~pm3rrr.study.model.plant.MechanicalModel`); :meth:`order0` and
    :meth:`first_order` then accept it as ``params``.  The functions are built with
    common-subexpression elimination, so calling them with CasADi symbols inlines the
    reduced expression.
    """

    def __init__(self, params: PlantParameters, parameter_input: bool = False):
        if parameter_input:
            psym, d = symbolic_parameters()
            extra, self._extra = [psym], [params.to_vector()]
        else:
            d, extra, self._extra = params.derived(), [], []
        self.parameter_input = parameter_input
        self.derived = d  # numeric, or symbolic with parameter_input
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
        cse = {"cse": True}
        pnames = ["params"] if parameter_input else []

        full_inputs = [eta, curv, eta_dot, curv_dot, *extra]
        # the full blocks (checks only) and the first-order terms (im only) are built when first
        # used: together they are two thirds of the build
        self._make_blocks = lambda: ca.Function(  # noqa: E731
            "ctrl_blocks",
            full_inputs,
            [m11, m12, m22, f1, f2, j11, j12, j22],
            ["eta", "m", "eta_dot", "m_dot", *pnames],
            ["M11", "M12", "M22", "f1", "f2", "J11", "J12", "J22"],
            cse,
        )
        self.pose_map = ca.Function("ctrl_pose_map", [eta, curv, *extra], [body.platform_pose])

        zero = ca.DM.zeros(3)
        at0 = lambda e: ca.substitute(e, ca.vertcat(curv, curv_dot), ca.vertcat(zero, zero))  # noqa: E731
        outs = [m11, m12, m22, j11, j12, j22, f1, f2, jac, ca.inv(jac)]
        self._order0 = ca.Function("ctrl_order0", [eta, eta_dot, *extra], [at0(o) for o in outs], cse)

        def first():
            h, v = ca.SX.sym("h", 3), ca.SX.sym("v", 3)
            df1 = ca.jtimes(f1, curv, h) + ca.jtimes(f1, curv_dot, v)
            df2 = ca.jtimes(f2, curv_dot, v)
            dj22 = ca.reshape(ca.jtimes(ca.vec(j22), curv, h), 3, 3)
            return ca.Function("ctrl_first_order", [eta, eta_dot, h, v, *extra], [at0(df1), at0(df2), at0(dj22)], cse)

        self._make_first = first

    @cached_property
    def blocks(self) -> ca.Function:
        """(eta, m, eta_dot, m_dot[, params]) -> the blocks M11 ... J22 of the full model."""
        return self._make_blocks()

    @cached_property
    def _first(self) -> ca.Function:
        return self._make_first()

    def _params(self, params):
        return ([self._extra[0] if params is None else params]) if self.parameter_input else []

    def order0(self, eta, eta_dot, params=None) -> Order0Terms:
        """Order-0 terms; arguments may be numbers or CasADi expressions."""
        return Order0Terms(*self._order0(eta, eta_dot, *self._params(params)))

    def first_order(self, eta, eta_dot, h, v, params=None) -> FirstOrderTerms:
        """The epsilon^2 coefficients applied to (h, v); arguments may be numbers or CasADi."""
        return FirstOrderTerms(*self._first(eta, eta_dot, h, v, *self._params(params)))

    def epsilon_derivatives(self, eta, eta_dot, params=None) -> dict[str, np.ndarray]:
        """The full 3x3 matrices df1/dm|0, df1/dmdot|0, df2/dmdot|0 (numeric; for checks)."""
        cols: dict[str, list] = {"df1_dm": [], "df1_dmdot": [], "df2_dmdot": []}
        for k in range(3):
            e = np.eye(3)[k]
            by_h = self.first_order(eta, eta_dot, e, np.zeros(3), params)
            by_v = self.first_order(eta, eta_dot, np.zeros(3), e, params)
            cols["df1_dm"].append(np.array(by_h.df1).ravel())
            cols["df1_dmdot"].append(np.array(by_v.df1).ravel())
            cols["df2_dmdot"].append(np.array(by_v.df2).ravel())
        return {name: np.column_stack(c) for name, c in cols.items()}

    def dj22_dm_along(self, eta, h, params=None):
        """(dJ22/dm|0 . h) at eta (3x3)."""
        return self.first_order(eta, ca.DM.zeros(3), h, ca.DM.zeros(3), params).dj22

    def first_order_pose(self, eta, curvature, params=None):
        """r = eta + J_ptheta^-1 phi_l m / l1 (paper eq. 24)."""
        return self.pose_map(eta, curvature, *self._params(params))

    def block_values(self, eta, curvature, eta_dot, curvature_rate, params=None):
        """M11, M12, M22, f1, f2, J11, J12, J22 at a general state."""
        return self.blocks(eta, curvature, eta_dot, curvature_rate, *self._params(params))
