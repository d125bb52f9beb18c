"""Kinematics of the 3RRR with assumed-mode active links (SPEC 2.1).

Symbolic builders (``leg_geometry``, ``rigid_motor_angles``) work on CasADi
expressions so that the Lagrangian, the controllers and the FMU code all use
one implementation.  :class:`Kinematics` wraps them as numeric functions with
reachability and singularity checks, and adds the rigid forward kinematics by
warm-started Newton iteration (SPEC 2.5).

Conventions: pose p = (x [m], y [m], phi [rad]); curvature m_i [1/m] at the
root of active link i; motor angles theta_i [rad] measured from the base x axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .parameters import DerivedPlant
from .workspace import DEFAULT_CONDITION_LIMIT


class KinematicsError(ValueError):
    """Base class of pose errors; the message says which leg and why."""


class UnreachablePoseError(KinematicsError):
    """A leg cannot close: the platform joint is out of the leg's reach."""


class SingularPoseError(KinematicsError):
    """The pose is at or near a singularity (condition number above the limit)."""


@dataclass
class LegGeometry:
    """CasADi expressions of one configuration: motor angles, elbows, closure margins."""

    theta: ca.SX  # (3,) motor angles [rad]
    elbows: ca.SX  # (3, 2) elbow joints B_i [m]
    platform_joints: ca.SX  # (3, 2) platform joints C_i [m]
    closure_cosine: ca.SX  # (3,) acos argument; |.| <= 1 when the leg closes


def rotation(angle):
    """2x2 rotation matrix of a CasADi scalar."""
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(ca.horzcat(c, -s), ca.horzcat(s, c))


def _column(v):
    """A CasADi column from a numpy 2-vector or a CasADi expression."""
    return v if isinstance(v, (ca.SX, ca.MX)) else ca.DM(v)


def platform_joints(d: DerivedPlant, pose) -> ca.SX:
    """C_i = (x, y) + R(phi) c_i, as a (3, 2) expression."""
    rot = rotation(pose[2])
    rows = [ca.transpose(pose[0:2] + rot @ _column(d.platform_joints_m[i])) for i in range(3)]
    return ca.vertcat(*rows)


def leg_geometry(d: DerivedPlant, pose, curvature) -> LegGeometry:
    """Exact inverse kinematics of the flexible legs (SPEC 2.1).

    The tip B_i lies at distance rho_i = sqrt(l1^2 + (phi_l m_i)^2) from A_i, at angle
    gamma_i = atan2(phi_l m_i, l1) ahead of the motor, and at distance l2 from C_i.
    With ``curvature = 0`` this is the rigid inverse kinematics.
    """
    return leg_geometry_at_tips(d, pose, [d.l1_m] * 3, [d.tip_shape_m2 * curvature[i] for i in range(3)])


def leg_geometry_at_tips(d: DerivedPlant, pose, axial, lateral) -> LegGeometry:
    """:func:`leg_geometry` for tips anywhere: tip i at (axial_i, lateral_i) [m] in the frame turning
    with theta_i (the paper's (l1, phi_l m_i); a richer plant's foreshortened, many-mode tip)."""
    joints = platform_joints(d, pose)
    thetas, elbows, cosines = [], [], []
    for i in range(3):
        a = _column(d.base_joints_m[i])
        diff = ca.transpose(joints[i, :]) - a
        dist = ca.norm_2(diff)
        tip = lateral[i]
        rho = ca.sqrt(axial[i] ** 2 + tip**2)
        gamma = ca.atan2(tip, axial[i])
        cosine = (rho**2 + dist**2 - d.l2_m**2) / (2 * rho * dist)
        chi = ca.atan2(diff[1], diff[0]) + d.sigma[i] * ca.acos(cosine)
        thetas.append(chi - gamma)
        elbows.append(ca.transpose(a + rho * ca.vertcat(ca.cos(chi), ca.sin(chi))))
        cosines.append(cosine)
    return LegGeometry(ca.vertcat(*thetas), ca.vertcat(*elbows), joints, ca.vertcat(*cosines))


def elbows_from_motors(d: DerivedPlant, theta, curvature) -> ca.SX:
    """B_i = A_i + R(theta_i) (l1, phi_l m_i): the elbow seen from the motor side."""
    rows = []
    for i in range(3):
        local = ca.vertcat(d.l1_m, d.tip_shape_m2 * curvature[i])
        rows.append(ca.transpose(_column(d.base_joints_m[i]) + rotation(theta[i]) @ local))
    return ca.vertcat(*rows)


def rigid_motor_angles(d: DerivedPlant, pose):
    """theta = IK_rigid(eta) as a CasADi expression."""
    return leg_geometry(d, pose, ca.SX.zeros(3)).theta


def forward_rigid_expression(d: DerivedPlant, theta, guess, iterations: int = 5):
    """eta = FK_rigid(theta) as an unrolled Newton iteration from ``guess`` (CasADi).

    Used inside the controllers and the FMUs, where the guess is a pose within a
    few mm of the answer (the last solution): Newton converges quadratically, so
    five steps reach machine precision, and AD through the converged iteration
    gives the implicit-function derivative deta/dtheta = J_ptheta^-1 (SPEC 2.5).
    Angle residuals are wrapped to (-pi, pi].
    """
    eta_sym = ca.SX.sym("eta", 3)
    theta_of_eta = rigid_motor_angles(d, eta_sym)
    jac_of_eta = ca.jacobian(theta_of_eta, eta_sym)
    eta = guess
    for _ in range(iterations):
        # substitute, not a nested Function: a symbolic plant leaves free parameters in it
        th, jac = ca.substitute([theta_of_eta, jac_of_eta], [eta_sym], [eta])
        residual = th - theta
        residual = ca.atan2(ca.sin(residual), ca.cos(residual))
        eta = eta - ca.solve(jac, residual)
    return eta


def wrap_angle(angle):
    """Wrap to (-pi, pi] (numpy)."""
    return np.mod(np.asarray(angle) + np.pi, 2 * np.pi) - np.pi


class Kinematics:
    """Numeric kinematics of one plant, with checks.

    ``condition_limit`` bounds cond(dtheta/deta) computed with the rotation scaled by
    the platform radius, so the number does not depend on the choice of units.
    """

    def __init__(self, derived: DerivedPlant, condition_limit: float = DEFAULT_CONDITION_LIMIT):
        self.derived = derived
        self.condition_limit = condition_limit
        pose = ca.SX.sym("p", 3)
        curv = ca.SX.sym("m", 3)
        flex = leg_geometry(derived, pose, curv)
        rigid = leg_geometry(derived, pose, ca.SX.zeros(3))
        q = ca.vertcat(pose, curv)
        self._ik_flex = ca.Function(
            "ik_flexible", [pose, curv], [flex.theta, flex.closure_cosine, flex.elbows, flex.platform_joints]
        )
        self._ik_rigid = ca.Function("ik_rigid", [pose], [rigid.theta, rigid.closure_cosine])
        self._jac_eta = ca.Function("dtheta_deta", [pose], [ca.jacobian(rigid.theta, pose)])
        self._jac_q = ca.Function("dtheta_dq", [pose, curv], [ca.jacobian(flex.theta, q)])
        self._scale = np.diag([1.0, 1.0, 1.0 / derived.platform_radius_m])

    # --- checks -------------------------------------------------------------
    def _check_closure(self, cosine: np.ndarray, pose: np.ndarray) -> None:
        for i, c in enumerate(np.ravel(cosine)):
            if not np.isfinite(c) or abs(c) > 1.0:
                raise UnreachablePoseError(
                    f"pose (x={pose[0]:.6g} m, y={pose[1]:.6g} m, phi={pose[2]:.6g} rad) is out of reach "
                    f"of leg {i + 1} (closure cosine {c:.4g}, must lie in [-1, 1])"
                )

    def condition_number(self, pose) -> float:
        """cond(dtheta/deta) with phi scaled by the platform radius."""
        jac = np.array(self._jac_eta(np.asarray(pose, float)))
        return float(np.linalg.cond(jac @ self._scale))

    def condition_numbers_along(self, poses: np.ndarray) -> np.ndarray:
        """:meth:`condition_number` of many poses (n, 3), one mapped call."""
        n = len(poses)
        jac = np.asarray(self._jac_eta.map(n)(np.asarray(poses, float).T))  # (3, 3n), blocks side by side
        stack = jac.reshape(3, n, 3).transpose(1, 0, 2) @ self._scale
        return np.linalg.cond(stack)

    def check_pose(self, pose) -> None:
        """Raise :class:`UnreachablePoseError` or :class:`SingularPoseError` for a bad rigid pose."""
        pose = np.asarray(pose, dtype=float)
        _, cosine = self._ik_rigid(pose)
        self._check_closure(np.array(cosine), pose)
        cond = self.condition_number(pose)
        if not np.isfinite(cond) or cond > self.condition_limit:
            raise SingularPoseError(
                f"pose (x={pose[0]:.6g} m, y={pose[1]:.6g} m, phi={pose[2]:.6g} rad) is near a singularity: "
                f"condition number {cond:.3g} exceeds the limit {self.condition_limit:.3g}"
            )

    # --- maps ---------------------------------------------------------------
    def inverse_rigid(self, pose) -> np.ndarray:
        """theta = IK_rigid(eta) [rad]; raises for unreachable poses."""
        pose = np.asarray(pose, dtype=float)
        theta, cosine = self._ik_rigid(pose)
        self._check_closure(np.array(cosine), pose)
        return np.array(theta).ravel()

    def inverse_rigid_along(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """theta = IK_rigid(eta) [rad] and the closure cosines for many poses (n, 3), one mapped call;
        no checks (the caller checks the cosines)."""
        theta, cosine = self._ik_rigid.map(len(poses))(np.asarray(poses, float).T)
        return np.asarray(theta).T, np.asarray(cosine).T

    def inverse_flexible(self, pose, curvature) -> np.ndarray:
        """theta = IK(p, m) of the bent legs [rad] (SPEC 2.1)."""
        pose = np.asarray(pose, dtype=float)
        theta, cosine, _, _ = self._ik_flex(pose, np.asarray(curvature, dtype=float))
        self._check_closure(np.array(cosine), pose)
        return np.array(theta).ravel()

    def joints(self, pose, curvature=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
        """Elbows B_i and platform joints C_i, each (3, 2) [m]."""
        _, _, elbows, plat = self._ik_flex(np.asarray(pose, float), np.asarray(curvature, float))
        return np.array(elbows), np.array(plat)

    def jacobian_theta_eta(self, pose) -> np.ndarray:
        """J_p_theta = dtheta/deta of the rigid legs (3x3)."""
        return np.array(self._jac_eta(np.asarray(pose, float)))

    def jacobian_theta_q(self, pose, curvature) -> np.ndarray:
        """dtheta/dq with q = (p, m) of the flexible legs (3x6)."""
        return np.array(self._jac_q(np.asarray(pose, float), np.asarray(curvature, float)))

    def forward_rigid(self, theta, guess, tol: float = 1e-12, max_iter: int = 50) -> np.ndarray:
        """eta = FK_rigid(theta) by Newton from ``guess`` (SPEC 2.5), numerically, with checks.

        Converges to the assembly mode nearest the guess; raises a
        :class:`KinematicsError` if the iteration leaves the workspace, meets a
        singularity or does not converge to ``tol`` (step norm, m and rad).
        """
        theta = np.asarray(theta, dtype=float)
        eta = np.array(guess, dtype=float)
        for _ in range(max_iter):
            self.check_pose(eta)
            residual = wrap_angle(self.inverse_rigid(eta) - theta)
            step = np.linalg.solve(self.jacobian_theta_eta(eta), residual)
            eta -= step
            if np.linalg.norm(step) < tol:
                self.check_pose(eta)
                return eta
        raise KinematicsError(
            f"rigid forward kinematics did not converge in {max_iter} Newton steps for theta={theta} rad"
        )
