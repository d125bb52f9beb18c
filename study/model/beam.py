"""One active link alone, clamped at the hub (motor locked), free or with a tip mass at the elbow:
its Rayleigh-Ritz frequencies on the plant's assumed modes against the Euler-Bernoulli values.

The exact clamped-free beam of length L, bending stiffness E I and line mass mu1 with a point mass
M_t at its tip has the frequencies omega_n = lambda_n^2 sqrt(E I / (mu1 L^4)), lambda_n the roots of

    1 + cos(lambda) cosh(lambda) + r lambda (cos(lambda) sinh(lambda) - sin(lambda) cosh(lambda)) = 0,

r = M_t / (mu1 L) (r = 0: the classical 1.8751, 4.6941, 7.8548, 10.9955).  The Ritz model is
(mu1 S2 + M_t phi phi') a'' + k_s a = 0 with the shape integrals of
:func:`~pm3rrr.study.model.lagrangian.link_shapes` (phi_k = psi_k(l1)); its frequencies bound the exact
ones from above and fall towards them as modes are added.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from scipy.optimize import brentq

from .lagrangian import link_shapes
from .parameters import PlantParameters


def frequency_equation(lam: float, mass_ratio: float) -> float:
    """The left side of the clamped-free (tip mass) frequency equation at lambda = beta L."""
    c, s, ch, sh = np.cos(lam), np.sin(lam), np.cosh(lam), np.sinh(lam)
    return 1.0 + c * ch + mass_ratio * lam * (c * sh - s * ch)


def euler_bernoulli_frequencies_hz(params: PlantParameters, count: int, tip_mass_kg: float = 0.0) -> np.ndarray:
    """The lowest ``count`` exact frequencies [Hz] of one active link, clamped, with a tip mass [kg]."""
    d = params.derived()
    ei = 3.0 * d.link_stiffness_nm3 / d.l1_m  # k_s = E I l1 / 3 (with stiffness_scale)
    ratio = tip_mass_kg / (d.mass_per_length_kg_m * d.l1_m)
    # scaled by cosh, whose growth would swamp the sign changes; roots lie about pi apart
    grid = np.linspace(1e-3, np.pi * (count + 1), 4000 * (count + 1))
    values = np.array([frequency_equation(x, ratio) / np.cosh(x) for x in grid])
    roots = [
        brentq(frequency_equation, a, b, args=(ratio,), xtol=1e-14)
        for a, b, fa, fb in zip(grid[:-1], grid[1:], values[:-1], values[1:])
        if fa * fb < 0
    ][:count]
    omega = np.array(roots) ** 2 * np.sqrt(ei / (d.mass_per_length_kg_m * d.l1_m**4))
    return omega / (2 * np.pi)


def ritz_link_frequencies_hz(params: PlantParameters, n_modes: int, tip_mass_kg: float = 0.0) -> np.ndarray:
    """The ``n_modes`` Rayleigh-Ritz frequencies [Hz] of the same link on the plant's assumed modes."""
    d = params.derived()
    shapes = link_shapes(d, n_modes)
    tip = np.array(shapes.tip_m2, float)
    mass = d.mass_per_length_kg_m * np.array(shapes.s2, float) + tip_mass_kg * np.outer(tip, tip)
    stiffness = d.link_stiffness_nm3 * np.eye(n_modes)
    return np.sqrt(sla.eigh(stiffness, mass, eigvals_only=True)) / (2 * np.pi)
