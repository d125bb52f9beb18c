"""Numerical helpers shared by the tests."""

from __future__ import annotations

import numpy as np


def random_poses(rng, home, n, spread=(0.03, 0.03, 0.15)):
    """Reachable poses around the home pose (within +-30 mm, +-0.15 rad)."""
    return home + rng.uniform(-1, 1, size=(n, 3)) * np.asarray(spread)


def central_difference(fun, x, h=1e-6):
    """Jacobian of fun at x by central differences (columns = inputs)."""
    x = np.asarray(x, float)
    f0 = np.asarray(fun(x), float).ravel()
    jac = np.zeros((f0.size, x.size))
    for k in range(x.size):
        dx = np.zeros_like(x)
        dx[k] = h
        jac[:, k] = (np.asarray(fun(x + dx), float).ravel() - np.asarray(fun(x - dx), float).ravel()) / (2 * h)
    return jac
