"""Slow control: backstepping on the rigid model (paper eqs. 13-20, SPEC 4).

tau0 = (J_ptheta')^-1 [(f1)0 + (M11)0 (Xd'' - (c1 + c2) e1' - (c1 c2 + 1) e1)],  e1 = eta - Xd.

On the rigid model this gives e1'' + (c1 + c2) e1' + (c1 c2 + 1) e1 = 0.
"""

from __future__ import annotations

import casadi as ca


def designed_acceleration(eta, eta_dot, ref, c1, c2):
    """eta'' of the slow closed loop [m/s^2, rad/s^2]; ``ref`` = [Xd, Xd', Xd'', ...]."""
    e1 = eta - ref[0]
    e1_dot = eta_dot - ref[1]
    return ref[2] - (c1 + c2) * e1_dot - (c1 * c2 + 1) * e1


def backstepping_torque(terms, acceleration):
    """tau0 [N m] (eq. 20) from the order-0 model ``terms`` and the designed eta''."""
    return ca.solve(ca.transpose(terms.jac_theta_eta), terms.f1 + terms.m11 @ acceleration)
