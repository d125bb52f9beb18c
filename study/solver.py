"""A thin, reporting wrapper around ``scipy.integrate.solve_ivp`` for stiff problems (SPEC 8).

Both the open-loop plant and the closed loop go through :func:`integrate`, so
every run carries the same solver statistics and failure report.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp

STIFF_METHODS = ("Radau", "BDF", "LSODA")


@dataclass
class SolverStats:
    """What the integrator did (steps, evaluations, LU decompositions, wall time [s])."""

    method: str
    steps: int
    nfev: int
    njev: int
    nlu: int
    wall_time_s: float
    success: bool
    message: str

    def as_dict(self) -> dict:
        return asdict(self)


class SolverFailure(RuntimeError):
    """The integration stopped early; ``t_fail_s`` and ``diverged`` say where and what."""

    def __init__(self, message: str, t_fail_s: float, diverged: list[str], stats: SolverStats):
        super().__init__(message)
        self.t_fail_s = t_fail_s
        self.diverged = diverged
        self.stats = stats


@dataclass
class Trajectory:
    """Samples on the output grid: ``t`` (n,) [s] and ``x`` (n, n_x)."""

    t: np.ndarray
    x: np.ndarray
    stats: SolverStats


def integrate(
    fun: Callable[[float, np.ndarray], np.ndarray],
    jac: Callable[[float, np.ndarray], np.ndarray] | None,
    x0: np.ndarray,
    t_stop: float,
    *,
    t_eval: np.ndarray | None = None,
    method: str = "Radau",
    rtol: float = 1e-8,
    atol: float | np.ndarray = 1e-10,
    max_step: float = np.inf,
    state_names: tuple[str, ...] | None = None,
) -> Trajectory:
    """Integrate x' = fun(t, x) on [0, t_stop] with a stiff method and an exact Jacobian.

    Raises :class:`SolverFailure` with the failure time and the state entries that
    grew largest relative to their tolerance when the solver gives up.
    """
    if method not in STIFF_METHODS:
        raise ValueError(f"method must be one of {STIFF_METHODS}, not {method!r}")
    kwargs = {} if jac is None else {"jac": jac}
    start = time.perf_counter()
    sol = solve_ivp(
        fun, (0.0, t_stop), np.asarray(x0, float), method=method, rtol=rtol, atol=atol,
        dense_output=True, max_step=max_step, **kwargs,
    )
    wall = time.perf_counter() - start
    stats = SolverStats(method, len(sol.t) - 1, int(sol.nfev), int(sol.njev), int(sol.nlu), wall,
                        bool(sol.success), str(sol.message))
    if not sol.success:
        last = sol.y[:, -1]
        scale = np.abs(last) / np.maximum(np.broadcast_to(atol, last.shape), 1e-300)
        worst = np.argsort(scale)[::-1][:3]
        names = [state_names[i] if state_names else f"x[{i}]" for i in worst]
        bad = [n for n, i in zip(names, worst) if not np.isfinite(last[i])] or names
        raise SolverFailure(f"{method} failed at t = {sol.t[-1]:.6g} s: {sol.message}; largest states: "
                            + ", ".join(bad), float(sol.t[-1]), bad, stats)
    grid = np.asarray(t_eval, float) if t_eval is not None else sol.t
    return Trajectory(grid, sol.sol(grid).T, stats)
