"""Assumed modes of a clamped active link: the Rayleigh-Ritz basis of the richer plant.

Link i deflects as w(s) = sum_k psi_k(s) a_ik, 0 <= s <= l1, with psi_k(s) = l1^2 P_k(s / l1)
and dimensionless polynomials P_k of xi = s / l1 (so every integral below is a number times a
power of l1, and a symbolic l1 works as well as a numeric one):

* P_1 = xi^2 (3 - xi) / 6, the paper's psi (static shape of a tip-loaded cantilever, P_1''(0) = 1);
* P_2, P_3, P_4 from xi^3, xi^4, xi^5 by Gram-Schmidt in the strain-energy inner product
  <f, g> = int f'' g'' dxi, each scaled to int P_k''^2 dxi = 1/3 like P_1.

The spaces span{P_1..P_n} (= span{xi^2..xi^(n+1)} for n >= 2) are nested, so the Rayleigh-Ritz
frequencies fall monotonically towards the Euler-Bernoulli values as modes are added, and the
strain energy stays 1/2 k_s sum_k a_ik^2 with the paper's k_s = E I l1 / 3 for every mode.
The amplitudes a_ik carry the unit 1/m (a_i1 is the root curvature when n = 1).

The strain gauge of link i sits at s_g = GAUGE_POSITION_FRACTION * l1 (the root, where the
paper's m_i is defined); it reads the bending curvature w''(s_g) = sum_k P_k''(xi_g) a_ik.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from numpy.polynomial import Polynomial

MAX_MODES_PER_LINK = 4
#: where the strain gauge sits, as a fraction of l1: at the root (the paper's m_i is the root curvature)
GAUGE_POSITION_FRACTION = 0.0
_STRAIN_NORM = 1.0 / 3.0  # int P_1''^2 dxi: every mode gets the paper's k_s


def _integral(p: Polynomial) -> float:
    """int_0^1 p(xi) dxi."""
    q = p.integ()
    return float(q(1.0) - q(0.0))


def _strain_product(f: Polynomial, g: Polynomial) -> float:
    return _integral(f.deriv(2) * g.deriv(2))


@cache
def dimensionless_basis(n_modes: int) -> tuple[Polynomial, ...]:
    """P_1..P_n (see the module docstring); raises ValueError outside 1..MAX_MODES_PER_LINK."""
    if not 1 <= n_modes <= MAX_MODES_PER_LINK:
        raise ValueError(f"modes per link must lie in 1..{MAX_MODES_PER_LINK}, not {n_modes}")
    basis = [Polynomial([0.0, 0.0, 0.5, -1.0 / 6.0])]
    for power in range(3, n_modes + 2):
        p = Polynomial([0.0] * power + [1.0])
        for b in basis:
            p = p - b * (_strain_product(p, b) / _strain_product(b, b))
        p = p * np.sqrt(_STRAIN_NORM / _strain_product(p, p))
        if p.deriv(2)(0.0) < 0:  # sign: positive root curvature, like P_1
            p = -p
        basis.append(p)
    return tuple(basis)


@dataclass(frozen=True)
class ShapeIntegrals:
    """Dimensionless integrals of P_1..P_n over xi in [0, 1] (numbers; scale with powers of l1).

    tip[k] = P_k(1); s1[k] = int xi P_k; s2[j, k] = int P_j P_k; strain[j, k] = int P_j'' P_k''
    (= delta_jk / 3); shortening[j, k] = int P_j' P_k' (axial shortening of the tip
    1/2 int w'^2 ds = 1/2 l1^3 a' shortening a); spin[j, k] = int P_j' P_k' (1 - xi^2) / 2
    (int_0^l1 s u(s) ds = 1/2 l1^5 a' spin a, with u(s) the shortening at s; the centrifugal
    stiffening of a turning link); gauge[k] = P_k''(xi_g).
    """

    n_modes: int
    tip: np.ndarray
    s1: np.ndarray
    s2: np.ndarray
    strain: np.ndarray
    shortening: np.ndarray
    spin: np.ndarray
    gauge: np.ndarray


@cache
def shape_integrals(n_modes: int) -> ShapeIntegrals:
    """The integrals of :class:`ShapeIntegrals` for ``n_modes`` assumed modes."""
    basis = dimensionless_basis(n_modes)
    xi = Polynomial([0.0, 1.0])
    weight = Polynomial([0.5, 0.0, -0.5])

    def clean(values):  # rounding noise of the Gram-Schmidt step where the exact value is 0
        values = np.asarray(values, float)
        return np.where(np.abs(values) < 1e-13, 0.0, values)

    def matrix(fn):
        return clean([[fn(p, q) for q in basis] for p in basis])

    return ShapeIntegrals(
        n_modes=n_modes,
        tip=clean([p(1.0) for p in basis]),
        s1=clean([_integral(xi * p) for p in basis]),
        s2=matrix(lambda p, q: _integral(p * q)),
        strain=matrix(_strain_product),
        shortening=matrix(lambda p, q: _integral(p.deriv() * q.deriv())),
        spin=matrix(lambda p, q: _integral(p.deriv() * q.deriv() * weight)),
        gauge=clean([p.deriv(2)(GAUGE_POSITION_FRACTION) for p in basis]),
    )


def gauge_weights(n_modes: int) -> np.ndarray:
    """Weights g_k with m_gauge = sum_k g_k a_ik: the curvature at the gauge divided by the paper's
    psi''(s_g), i.e. the one-mode coordinate the controllers expect (g = [1] for one mode)."""
    s = shape_integrals(n_modes)
    return s.gauge / s.gauge[0]
