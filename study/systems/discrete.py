"""Exact discretization of a sampled-data system's linearization over one sample period.

A system with memory (:class:`~.system.System`: states x integrated between the instants k T,
memory d replaced by ``update`` at each instant and held in between) linearized at an
equilibrium (x*, d*) advances from just before one instant to just before the next by

    xi_k+1 = Phi xi_k,   xi = (dx, dd),   Phi = e^(M T) [[I, 0], [U_x, U_d]],

the update first (U_x = d update/dx, U_d = d update/dd, at the instant), then the flow over the
period: M = [[A, F], [0, H]] with A = d xdot/dx and F = d xdot/dd (at the instant: no time since
it), the memory held (H = 0) except the cells that a :class:`HeldLag` moves between the instants
(a drive's first-order current loop: the cell that holds the output's value at the last instant
follows the held target, y' = a (target - y), which is exactly how its system solves the lag in
closed form).  Inputs u held over the period enter the same block exponential as constant states
(the exact zero-order hold).  Everything is python-control / scipy's matrix exponential on the
exact Jacobians CasADi gives; nothing about the system's update order is restated here: it is the
system's ``update`` function, differentiated.

Quantization and noise are not linear and are left out: the caller linearizes with them off.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.linalg import expm

from .system import ARGUMENTS, BoundSystem, System, system_symbols


@dataclass(frozen=True)
class HeldLag:
    """An output of a system with memory that follows a held target through a first-order lag
    between the instants: y(t) = target + (y_k - target) e^(-a (t - t_k)) with ``start`` the
    memory cells holding y_k (its value at the last instant t_k, kept in ``since``), ``target`` the
    cells holding what it goes to and ``rate`` the parameter a [1/s] (0: y = target, no lag).
    Names are the system's own (a composite's part prefix is added by :meth:`prefixed`)."""

    output: str
    start: str
    target: str
    rate: str
    since: str

    def prefixed(self, part: str) -> HeldLag:
        return HeldLag(*(f"{part}.{v}" for v in (self.output, self.start, self.target, self.rate, self.since)))


def memory_cells(system: System, prefix: str) -> list[int]:
    """Indices of the memory cells named ``prefix[1]``, ``prefix[2]`` ... (or ``prefix`` alone)."""
    names = [s.name for s in system.memory]
    cells = [k for k, n in enumerate(names) if n == prefix or (n.startswith(prefix + "[") and n.endswith("]"))]
    if not cells:
        raise KeyError(f"system {system.name} has no memory cells {prefix!r}")
    return cells


def sampled_jacobians(system: System) -> ca.Function:
    """(t, x, u, p, d) -> (A, F, B, U_x, U_d): d xdot/d(x, d, u) and d update/d(x, d), dense
    (CasADi's AD through the inlined parts); cached on the system."""
    cache = system.__dict__.setdefault("_sampled_jacobians", {})
    if "f" not in cache:
        dyn, upd = system.functions["dynamics"], system.functions["update"]
        kind = ca.SX if dyn.is_a("SXFunction") else ca.MX
        t, x, u, p, d = system_symbols(system, kind)
        xdot = dyn.call([t, x, u, p, d], True, False)[0]
        d_next = upd.call([t, x, u, p, d], True, False)[0]
        out = [ca.densify(ca.jacobian(e, v)) for e, v in ((xdot, x), (xdot, d), (xdot, u), (d_next, x), (d_next, d))]
        cache["f"] = ca.Function(f"{system.name}_sampled_jac", [t, x, u, p, d], out, list(ARGUMENTS), list("AFBXD"))
    return cache["f"]


@dataclass(frozen=True)
class DiscreteLinearization:
    """The one-period map of a sampled-data system at an equilibrium.

    ``phi`` (n, n) acts on xi = (dx, dd) just before an instant, restricted to the ``kept`` entries
    of (x, d) (indices into the states then the memory cells, see :func:`loop_cells`);
    ``gamma`` (n, n_u): the inputs held over the period; ``period_s`` T; ``names``: the kept
    entries' names; ``flow``: the full interval map e^(M T) over (x, d, u), before restriction."""

    phi: np.ndarray
    gamma: np.ndarray
    period_s: float
    names: tuple[str, ...]
    kept: np.ndarray
    flow: np.ndarray

    @property
    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.phi) if self.phi.size else np.zeros(0, complex)

    @property
    def spectral_radius(self) -> float:
        """max |z| (< 1: asymptotically stable)."""
        z = self.eigenvalues
        return float(np.abs(z).max()) if z.size else 0.0


def interval_generator(
    system: System, jac: Sequence[np.ndarray], values: np.ndarray, lags: Sequence[HeldLag]
) -> np.ndarray:
    """M over (x, d, u) of the flow between two instants (see the module docstring)."""
    a, f, b = (np.asarray(m, float) for m in jac[:3])
    n_x, n_d, n_u = system.n_states, system.n_memory, system.n_inputs
    m = np.zeros((n_x + n_d + n_u,) * 2)
    m[:n_x, :n_x], m[:n_x, n_x : n_x + n_d], m[:n_x, n_x + n_d :] = a, f, b
    for lag in lags:
        rate = float(values[system.parameter_index(lag.rate)])
        for i, j in zip(memory_cells(system, lag.start), memory_cells(system, lag.target)):
            m[n_x + i, n_x + i] -= rate
            m[n_x + i, n_x + j] += rate
    return m


def block_expm(m: np.ndarray) -> np.ndarray:
    """e^m, exponentiating only the entries on a nonzero row or column (the others' rows and columns
    of e^m are those of the identity: a held cell stays where it is)."""
    active = np.flatnonzero(np.any(m != 0, axis=1) | np.any(m != 0, axis=0))
    out = np.eye(m.shape[0])
    out[np.ix_(active, active)] = expm(m[np.ix_(active, active)])
    return out


def loop_cells(phi: np.ndarray, core: Sequence[int] | np.ndarray) -> np.ndarray:
    """The entries of the map ``phi`` that are on a loop through the ``core`` entries: those the
    core reaches (through the nonzero entries of ``phi``) and that reach the core, with the core.
    The others only feed it or only listen to it (a noise generator, the held copies of outputs);
    the eigenvalues of the map are theirs and the loop's, so leaving them out keeps the loop's."""
    n = phi.shape[0]
    edge = np.abs(phi) > 0  # edge[i, j]: entry j drives entry i

    def reach(start: np.ndarray, forward: bool) -> np.ndarray:
        seen = np.zeros(n, bool)
        seen[start] = True
        frontier = seen.copy()
        while frontier.any():
            nxt = (edge[:, frontier].any(axis=1) if forward else edge[frontier, :].any(axis=0)) & ~seen
            seen |= nxt
            frontier = nxt
        return seen

    core_idx = np.asarray(core, int)
    return np.flatnonzero(reach(core_idx, True) & reach(core_idx, False))


def discretize(
    bound: BoundSystem,
    t_s: float,
    x: np.ndarray,
    d: np.ndarray,
    period_s: float,
    lags: Sequence[HeldLag] = (),
    core: Sequence[int] | None = None,
    jacobians: ca.Function | None = None,
) -> DiscreteLinearization:
    """The one-period map of ``bound`` at (``t_s``, ``x``, ``d``) with zero inputs, ``d`` the
    memory as the instant ``t_s`` leaves it (a lag's ``since`` at ``t_s``: no time since it).

    ``core``: the states (indices into x) the loop is about (default: all), see :func:`loop_cells`."""
    system = bound.system
    n_x, n_d = system.n_states, system.n_memory
    u = np.zeros(system.n_inputs)
    jac = [np.asarray(m, float) for m in (jacobians or sampled_jacobians(system))(t_s, x, u, bound.values, d)]
    flow = block_expm(interval_generator(system, jac, bound.values, lags) * period_s)
    jump = np.eye(n_x + n_d)
    jump[n_x:, :n_x], jump[n_x:, n_x:] = jac[3], jac[4]
    full = flow[: n_x + n_d, : n_x + n_d] @ jump
    gamma_full = flow[: n_x + n_d, n_x + n_d :]
    kept = loop_cells(full, np.arange(n_x) if core is None else core)
    names = tuple([*system.state_names, *(s.name for s in system.memory)][k] for k in kept)
    return DiscreteLinearization(full[np.ix_(kept, kept)], gamma_full[kept], float(period_s), names, kept, flow)


def equivalent_poles(z: np.ndarray, period_s: float) -> np.ndarray:
    """s = ln(z) / T [1/s] of each eigenvalue z (principal branch: |Im s| <= pi / T, the Nyquist
    band; z = 0, a pure delay, gives -inf)."""
    z = np.asarray(z, complex)
    with np.errstate(divide="ignore"):
        return np.log(z) / period_s
