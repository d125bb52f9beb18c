"""Fast control: sliding mode on the fast subsystem (paper eqs. 32-38, 49; SPEC 4).

tau_f = ((J12)0' J_ptheta')^-1 [-K_f X^f2 + (J22)0 k~ X^f1 - K_f S^ - Delta1 sat(S^ / Delta2)],
S^ = K_f X^f1 + X^f2.  The switching term opposes S (SPEC 9.2); sat is elementwise (eq. 38).
"""

from __future__ import annotations

import casadi as ca

from pm3rrr.study.systems.symbolic import solve


def saturation(s):
    """sat of eq. 38 applied to s = S / Delta2: clipped to [-1, 1] elementwise."""
    return ca.fmin(ca.fmax(s, -1.0), 1.0)


def sliding_torque(terms, xf1_hat, xf2_hat, k_tilde, k_f, delta1, delta2, switching="sat", stiffness_cancelling=1.0):
    """tau_f [N m] from the fast-variable estimates; ``stiffness_cancelling`` (0 or 1, a number or a
    parameter) weighs the (J22)0 k~ X^f1 term (0 * term + body is body exactly: im_nc's numbers)."""
    surface = k_f * xf1_hat + xf2_hat
    switch = saturation(surface / delta2) if switching == "sat" else ca.sign(surface)
    body = -k_f * xf2_hat - k_f * surface - delta1 * switch
    body = body + stiffness_cancelling * (terms.j22 @ (k_tilde * xf1_hat))
    gain = ca.transpose(terms.j12) @ ca.transpose(terms.jac_theta_eta)
    return solve(gain, body)
