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
