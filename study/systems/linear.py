"""Linearization of a system at an operating point into a python-control ``StateSpace``.

A :class:`~.system.BoundSystem` linearized at (t, x, u, d) is

    dx' = A dx + B du,   dy = C dx + D du,

with A = d xdot/dx, B = d xdot/du, C = dy/dx and D = dy/du the exact Jacobians CasADi gives by
automatic differentiation of the system's ``dynamics`` (:func:`~.system.jacobian_function`, the
same Jacobian the scipy integrators use).  The ``StateSpace`` carries the system's names: its
states by their signal names (``plant/x_m``, ``controller/observer_xf1[1]``), its inputs and
outputs by their ports' signals (``actuator/disturbance[1]``, ``plant/elastic_x``; python-control
reserves the dot, so a composite's ``part.signal`` is written ``part/signal``), and
``sys.output_labels.index("plant/elastic_x")`` finds a channel by name.  Units are the
signals' (SI); time is in s, so poles are in 1/s.

The operating point need not be an equilibrium: away from one (along a trajectory) the result is
the frozen-time linearization, and :attr:`Linearization.drift` (xdot at the point) says how far
from rest it is.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import control as ct
import numpy as np

from .derived import jacobian_function
from .system import BoundSystem


def control_name(name: str) -> str:
    """A signal's name as python-control takes it: a composite's ``part.signal`` as ``part/signal``
    (python-control keeps the dot for its own ``system.signal`` references)."""
    return name.replace(".", "/")


def signal_names(ports) -> list[str]:
    """The scalar names of ``ports`` in vector order (a port's signals, one after the other), as
    python-control takes them (:func:`control_name`)."""
    return [control_name(s.name) for port in ports for s in port.signals]


@dataclass(frozen=True)
class Linearization:
    """A linearized system and where it was taken.

    ``state_space``: python-control's ``StateSpace`` (named states, inputs, outputs; time in s);
    ``t_s``, ``x``, ``u``, ``d``: the operating point; ``drift``: xdot there (zero at an
    equilibrium, in the states' units per s); ``kept``: the indices of the system's states that the
    state space keeps (see :func:`without_inert_states`)."""

    state_space: ct.StateSpace
    t_s: float
    x: np.ndarray
    u: np.ndarray
    d: np.ndarray
    drift: np.ndarray
    kept: np.ndarray

    @property
    def poles(self) -> np.ndarray:
        """Eigenvalues of A [1/s], sorted by real part, then imaginary part."""
        return np.sort_complex(np.linalg.eigvals(self.state_space.A)) if self.state_space.nstates else np.zeros(0)


def linearize(
    bound: BoundSystem,
    t_s: float = 0.0,
    x=None,
    u=None,
    d=None,
    outputs: Sequence[str] | None = None,
    drop_inert: bool = True,
) -> Linearization:
    """``bound`` linearized at (``t_s`` [s], ``x``, ``u``, ``d``) (defaults: its initial state and
    memory, zero inputs), with the output ports ``outputs`` (default: all).

    ``drop_inert``: leave out the states that nothing drives and that drive nothing (a row and a
    column of zeros in A, a zero row of B and a zero column of C: bs's unused observer states,
    whose zero eigenvalues are not poles of the loop)."""
    system = bound.system
    x0, d0 = bound.initial_state(t_s) if x is None or d is None else (None, None)
    x = np.asarray(x0 if x is None else x, float)
    d = np.asarray(d0 if d is None else d, float)
    u = np.zeros(system.n_inputs) if u is None else np.asarray(u, float)
    ports = tuple(system.output_names) if outputs is None else tuple(outputs)
    A, B, C, D = (np.array(m, float) for m in jacobian_function(system, ports)(t_s, x, u, bound.values, d))
    drift = np.array(system.functions["dynamics"](t_s, x, u, bound.values, d)[0], float).ravel()
    out_ports = [next(p for p in system.outputs if p.name == name) for name in ports]
    states = [control_name(n) for n in system.state_names]
    kept = np.arange(system.n_states)
    if drop_inert:
        kept = np.flatnonzero(~inert_states(A, B, C))
        A, B, C = A[np.ix_(kept, kept)], B[kept, :], C[:, kept]
        states = [states[k] for k in kept]
    ss = ct.StateSpace(
        A,
        B,
        C,
        D,
        inputs=signal_names(system.inputs),
        outputs=signal_names(out_ports),
        states=states,
        name=control_name(system.name),
    )
    return Linearization(ss, float(t_s), x, u, d, drift, kept)


def inert_states(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Mask of the states with A[k, :] = 0, A[:, k] = 0, B[k, :] = 0 and C[:, k] = 0."""
    return (
        ~np.any(A != 0, axis=1)
        & ~np.any(A != 0, axis=0)
        & ~np.any(B != 0, axis=1)
        & ~(np.any(C != 0, axis=0) if C.size else np.zeros(A.shape[0], bool))
    )


def damping(poles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(natural frequency [Hz], damping ratio [1]) of each pole: |lambda| / 2 pi and -Re / |lambda|."""
    poles = np.asarray(poles, complex)
    magnitude = np.abs(poles)
    zeta = np.divide(-poles.real, magnitude, out=np.ones_like(magnitude), where=magnitude > 0)
    return magnitude / (2 * np.pi), zeta
