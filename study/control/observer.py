"""High-gain observer of the fast variables (paper eq. 39; SPEC 4).

eps dX^f1/dt = X^f2 + (H_p / eps1) (X_f1 - X^f1)
eps dX^f2/dt = (H_v / eps1^2) (X_f1 - X^f1)

Error dynamics: eps eps1 Z' = A0 Z with A0 = [[-H_p, 1], [-H_v, 0]] per leg, so the
estimation error decays with the eigenvalues of A0 / (eps eps1).
"""

from __future__ import annotations

import numpy as np


def observer_derivative(xf1_measured, xf1_hat, xf2_hat, eps, eps1, h_p, h_v):
    """(dX^f1/dt, dX^f2/dt) [1/s] (CasADi or numpy)."""
    innovation = xf1_measured - xf1_hat
    return (xf2_hat + (h_p / eps1) * innovation) / eps, (h_v / eps1**2) * innovation / eps


def observer_poles(eps, eps1, h_p, h_v) -> np.ndarray:
    """The two poles [1/s] of each leg's observer error."""
    return np.roots([1.0, h_p, h_v]) / (eps * eps1)


def observer_matrices(eps, eps1, h_p, h_v) -> tuple[np.ndarray, np.ndarray]:
    """A (2, 2) and B (2,) of one leg's observer, d/dt (X^f1, X^f2) = A (X^f1, X^f2) + B X_f1 [1/s]:
    eq. 39 as a linear system (what :func:`observer_derivative` evaluates)."""
    a = np.array([[-h_p / eps1, 1.0], [-h_v / eps1**2, 0.0]]) / eps
    b = np.array([h_p / eps1, h_v / eps1**2]) / eps
    return a, b


def discretized_observer(a: np.ndarray, b: np.ndarray, period_s: float, method: str):
    """(Phi, Gamma, D) of one leg's observer advanced from instant to instant with the gauge sample
    y_k: the estimate is X^_k = z_k + D y_k and z_k+1 = Phi z_k + Gamma y_k.

    ``euler``: forward Euler, Phi = I + T A, Gamma = T B, D = 0 (stable only for |1 + T lambda| < 1);
    ``zoh``: exact for y held over the period, Phi = e^(A T), Gamma = int_0^T e^(A s) ds B, D = 0
    (Van Loan's block exponential); ``tustin``: the trapezoidal rule
    X^_k+1 = X^_k + T/2 (f_k + f_k+1), made causal by z = X^ - G y, G = T/2 (I - A T/2)^-1 B:
    Phi = (I - A T/2)^-1 (I + A T/2), Gamma = (Phi + I) G, D = G (stable for every T)."""
    from scipy.linalg import expm

    eye = np.eye(2)
    if method == "euler":
        return eye + period_s * a, period_s * b, np.zeros(2)
    if method == "zoh":
        block = np.zeros((3, 3))
        block[:2, :2], block[:2, 2] = a, b
        e = expm(block * period_s)
        return e[:2, :2], e[:2, 2], np.zeros(2)
    if method == "tustin":
        m = np.linalg.inv(eye - 0.5 * period_s * a)
        phi = m @ (eye + 0.5 * period_s * a)
        g = 0.5 * period_s * (m @ b)
        return phi, (phi + eye) @ g, g
    raise ValueError(f"unknown observer discretization {method!r}; use euler, zoh or tustin")
