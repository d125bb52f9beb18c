"""Desired platform trajectories X_d(t) with derivatives up to the 4th (SPEC 5).

Each trajectory is one CasADi expression of t; its derivatives come from AD, so
the controllers (which need X_d to its 4th derivative, SPEC 4) and the metrics
read the same numbers.
"""

from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

#: Rest-to-rest blend s(tau) = 126 tau^5 - 420 tau^6 + 540 tau^7 - 315 tau^8 + 70 tau^9
#: (paper eq. 71 with its 125 corrected to 126, SPEC 9.1).
POLY9_COEFFICIENTS = {5: 126.0, 6: -420.0, 7: 540.0, 8: -315.0, 9: 70.0}
N_DERIVATIVES = 4


def poly9_blend(tau):
    """s(tau) on [0, 1], held at 0 before and 1 after (CasADi or float)."""
    clipped = ca.fmin(ca.fmax(tau, 0.0), 1.0)
    return sum(c * clipped**k for k, c in POLY9_COEFFICIENTS.items())


def reference_expressions(t: ca.SX, start, displacement, duration_s) -> list:
    """X_d and its time derivatives 1..4 as CasADi expressions of the symbol ``t``.

    ``start``, ``displacement`` and ``duration_s`` may be numbers or CasADi
    expressions (the trajectory as parameters of the controllers).
    """
    derivs = [start + displacement * poly9_blend(t / duration_s)]
    for _ in range(N_DERIVATIVES):
        derivs.append(ca.jacobian(derivs[-1], t))
    return derivs


class Trajectory:
    """X_d(t) = start + displacement * s(t / duration) [m, m, rad]; a hold when displacement = 0."""

    def __init__(self, start, displacement=(0.0, 0.0, 0.0), duration_s: float = 1.0):
        self.start = np.asarray(start, dtype=float)
        self.displacement = np.asarray(displacement, dtype=float)
        self.duration_s = float(duration_s)

    @cached_property
    def function(self) -> ca.Function:
        """t -> X_d and its derivatives 1..4, built at its first use (a run that reads only the
        start pose builds nothing)."""
        t = ca.SX.sym("t")
        derivs = reference_expressions(t, ca.DM(self.start), ca.DM(self.displacement), self.duration_s)
        return ca.Function("trajectory", [t], derivs, ["t"], [f"d{k}" for k in range(N_DERIVATIVES + 1)])

    def symbolic(self, t) -> list:
        """[X_d, X_d', X_d'', X_d''', X_d''''] as expressions of a CasADi ``t``."""
        return list(self.function(t))

    def evaluate(self, times) -> np.ndarray:
        """Array (n_times, 5, 3): derivatives 0..4 at each time [SI units / s^k]."""
        times = np.atleast_1d(np.asarray(times, dtype=float))
        mapped = self.function.map(len(times))
        outs = mapped(times.reshape(1, -1))
        return np.stack([np.array(o).T for o in outs], axis=1)
