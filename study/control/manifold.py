"""Integral-manifold terms (paper eqs. 9, 24, 29; SPEC 4).

With z1 = m / eps^2 and k~ = k_s eps^2, the slow manifold of the curvature is
z1 = h10 + eps^2 h12 (h11 = 0, tau1 = 0).  All matrices are the order-0 terms of
the controllers' model (:class:`~pm3rrr.study.model.ctrlmodel.Order0Terms`).

h10' and h10'' are exact total time derivatives along the slow closed loop
(eta'' = the designed acceleration), computed by AD through the model and the
reference (which therefore enters to its 4th derivative); never by finite
differences of signals.
"""

from __future__ import annotations

import casadi as ca


def h10(terms, tau0, k_tilde):
    """Order-0 manifold (eq. 9): ((J22)0 k~)^-1 [(J12)0' J' tau0 - (J12)0' (f1)0 - (J22)0 (f2)0]."""
    j12t = ca.transpose(terms.j12)
    rhs = j12t @ ca.transpose(terms.jac_theta_eta) @ tau0 - j12t @ terms.f1 - terms.j22 @ terms.f2
    return ca.solve(terms.j22 * k_tilde, rhs)


def h10_reduced(terms, acceleration, k_tilde):
    """h10 of eq. 9 with tau0 of eq. 20 substituted: -((M12)0' eta'' + (f2)0) / k~.

    Exactly equal to :func:`h10` (J' tau0 = (f1)0 + (M11)0 eta'' and, by the Schur complement,
    (J12)0' (M11)0 = -(J22)0 (M12)0'): the second row of the equations of motion at m = 0 with
    the designed eta''.  Far smaller to differentiate twice along the flow.
    """
    return -(ca.transpose(terms.m12) @ acceleration + terms.f2) / k_tilde


def along_flow(expr, slow_state, flow):
    """Total time derivative of ``expr(slow_state)`` along ``slow_state' = flow``."""
    return ca.jtimes(expr, slow_state, flow)


def corrective_torque(terms, first, h, h_dot, h_ddot, jac_inv_dot, k_tilde, c1, c2, phi_l, l1):
    """tau2 [N m per eps^2] of eq. 29 (SPEC 4 reading; the applied torque is eps^2 tau2).

    ``first`` holds the epsilon^2 coefficients along (h10, h10') (:class:`FirstOrderTerms`:
    ``dj22`` is the paper's (J22)2/2); ``jac_inv_dot`` is d/dt J_ptheta^-1.
    """
    jinv = terms.jac_eta_theta
    m11 = terms.m11
    j12_j22inv = -ca.solve(m11, terms.m12)  # = J12 (J22)^-1 by the Schur complement
    bracket = (
        (c1 + c2) * jinv @ (phi_l * h_dot) / l1
        + (c1 * c2 + 1) * jinv @ (phi_l * h) / l1
        - ca.solve(m11, first.df1)
        + j12_j22inv @ first.dj22 @ (terms.f2 + k_tilde * h)
        + j12_j22inv @ h_ddot
        + (jinv @ (phi_l * h_ddot) + jac_inv_dot @ (phi_l * h_dot)) / l1
        + terms.j12 @ first.df2
    )
    return -ca.solve(ca.transpose(terms.jac_theta_eta), m11 @ bracket)


def h12(terms, first, tau2, h, h_ddot, k_tilde):
    """Second-order manifold term (eq. 9, SPEC 4 reading); ``first`` as in :func:`corrective_torque`."""
    j12t = ca.transpose(terms.j12)
    rhs = (
        j12t @ ca.transpose(terms.jac_theta_eta) @ tau2
        - h_ddot
        - j12t @ first.df1
        - first.dj22 @ (terms.f2 + k_tilde * h)
        - terms.j22 @ first.df2
    )
    return ca.solve(terms.j22 * k_tilde, rhs)
