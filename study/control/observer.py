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


def fast_variable_model(eps: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, G) of the model the observer of eq. 39 is built on, per leg, in real time [1/s]:
    eps dX_f1/dt = X_f2, dX_f2/dt = w (the double integrator in the fast time scale t / eps, its
    unknown acceleration w a white process noise)."""
    return np.array([[0.0, 1.0 / eps], [0.0, 0.0]]), np.array([0.0, 1.0])


def discrete_process_noise(a: np.ndarray, g: np.ndarray, psd: float, period_s: float) -> np.ndarray:
    """Q_d = int_0^T e^(A s) G q G' e^(A' s) ds: white noise of spectral density ``psd`` through G,
    accumulated over one period (Van Loan's block exponential)."""
    from scipy.linalg import expm

    n = a.shape[0]
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n], block[:n, n:], block[n:, n:] = -a, psd * np.outer(g, g), a.T
    e = expm(block * period_s)
    phi = e[n:, n:].T
    q = phi @ e[:n, n:]
    return 0.5 * (q + q.T)


def kalman_gain(eps: float, period_s: float, process_noise_psd: float, measurement_variance: float):
    """The steady-state Kalman filter of one leg's fast variables (:func:`fast_variable_model`)
    sampled every ``period_s`` with X_f1 measured: (A_d, L, P) with A_d = e^(A T), the current
    estimator's gain L (x^_k = x-_k + L (y_k - x-_k,1), x-_k+1 = A_d x^_k) and P the predicted
    error covariance, the solution of the discrete Riccati equation (python-control ``dlqe``).

    ``process_noise_psd``: q of w [(N^(1/2) m^(1/2)/s)^2/s]; ``measurement_variance``: the
    variance of a sample of X_f1 [(N m^2)^2] (the gauge noise and the ADC's step, mapped)."""
    import control as ct
    from scipy.linalg import expm

    if not measurement_variance > 0:
        raise ValueError("a Kalman observer needs a noisy measurement (variance > 0): give the board's gauge noise")
    a, g = fast_variable_model(eps)
    a_d = expm(a * period_s)
    q_d = discrete_process_noise(a, g, process_noise_psd, period_s)
    c = np.array([[1.0, 0.0]])
    # dlqe's G, QN: the process noise enters as the full Q_d (G = I), its R the measurement's variance
    _, p, _ = ct.dlqe(a_d, np.eye(2), c, q_d, np.array([[measurement_variance]]))
    gain = p @ c.T / (c @ p @ c.T + measurement_variance)
    return a_d, gain.ravel(), p


def kalman_observer(eps: float, period_s: float, process_noise_psd: float, measurement_variance: float):
    """(Phi, Gamma, D) of the steady-state Kalman filter (:func:`kalman_gain`) in the board's
    observer form X^_k = z_k + D y_k, z_k+1 = Phi z_k + Gamma y_k, exactly: with z_k = (I - L C) x-_k,
    D = L, Phi = (I - L C) A_d and Gamma = (I - L C) A_d L (C = [1, 0])."""
    a_d, gain, _ = kalman_gain(eps, period_s, process_noise_psd, measurement_variance)
    m = np.eye(2) - np.outer(gain, [1.0, 0.0])
    phi = m @ a_d
    return phi, phi @ gain, gain
