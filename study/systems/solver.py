"""A thin, reporting wrapper around ``scipy.integrate.solve_ivp`` for stiff problems (SPEC 8).

Both the open-loop plant and the closed loop go through :func:`integrate`, so
every run carries the same solver statistics and failure report.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

STIFF_METHODS = ("Radau", "BDF", "LSODA")
#: Errors a step may raise on a diverging model (CasADi raises RuntimeError); they fail the run, not the program.
NUMERICAL_ERRORS = (ArithmeticError, ValueError, RuntimeError)
#: Progress is reported at most this often [s of wall time], so the callback stays cheap.
PROGRESS_INTERVAL_S = 0.1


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


@dataclass(frozen=True)
class SolverLimits:
    """Work allowed for one integration; ``names`` say how the user raises each (for messages)."""

    max_steps: int | None = None
    max_wall_time_s: float | None = None
    steps_name: str = "max_steps"
    wall_time_name: str = "max_wall_time_s"

    def stopped(self, steps: int, elapsed_s: float) -> str | None:
        """The failure message when ``steps`` / ``elapsed_s`` [s] break a limit (with its fix), or None."""
        problem = self.exceeded(steps, elapsed_s)
        if problem is None:
            return None
        return (
            f"stopped: {problem}. Fix: raise the limit (limits: in the study file) if the run is meant to be "
            "this long, or check the gains for an unreasonably stiff loop"
        )

    def exceeded(self, steps: int, elapsed_s: float) -> str | None:
        """Which limit ``steps`` / ``elapsed_s`` [s] break, as a sentence, or None."""
        if self.max_steps is not None and steps >= self.max_steps:
            return f"{steps} steps reached the limit {self.steps_name} = {self.max_steps}"
        if self.max_wall_time_s is not None and elapsed_s >= self.max_wall_time_s:
            return (
                f"{elapsed_s:.1f} s of wall time reached the limit {self.wall_time_name} = {self.max_wall_time_s:g} s"
            )
        return None


@dataclass
class Solution:
    """Samples on the output grid: ``t`` (n,) [s] and ``x`` (n, n_x)."""

    t: np.ndarray
    x: np.ndarray
    stats: SolverStats


def largest_states(x: np.ndarray, atol, state_names) -> list[str]:
    """Names of the (at most 3) entries of ``x`` largest relative to their tolerance; non-finite ones first."""
    scale = np.abs(x) / np.maximum(np.broadcast_to(atol, x.shape), 1e-300)
    worst = np.argsort(np.nan_to_num(scale, nan=np.inf))[::-1][:3]
    names = [state_names[i] if state_names else f"x[{i}]" for i in worst]
    return [n for n, i in zip(names, worst) if not np.isfinite(x[i])] or names


def failure(stats: SolverStats, t_fail_s: float, x, atol, state_names, limited: bool) -> SolverFailure:
    """The :class:`SolverFailure` of a run stopped at ``t_fail_s`` [s] in state ``x`` for the reason in
    ``stats.message``: it names the largest states, unless a limit (``limited``) stopped it."""
    bad = [] if limited else largest_states(x, atol, state_names)
    states = f"; largest states: {', '.join(bad)}" if bad else ""
    return SolverFailure(
        f"{stats.method} failed at t = {t_fail_s:.6g} s: {stats.message}{states}", t_fail_s, bad, stats
    )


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
    limits: SolverLimits | None = None,
    on_time: Callable[[float], None] | None = None,
) -> Solution:
    """Integrate x' = fun(t, x) on [0, t_stop] [s] with a stiff method and an exact Jacobian.

    Steps the scipy solver one step at a time (the same numerics as ``solve_ivp``),
    so ``limits`` (steps, wall time [s]) are enforced between steps and
    ``on_time(t)`` sees the simulated time [s] at most every PROGRESS_INTERVAL_S.
    Raises :class:`SolverFailure` with the failure time and the state entries that
    grew largest relative to their tolerance when the solver gives up or a limit is hit.
    """
    if method not in STIFF_METHODS:
        raise ValueError(f"method must be one of {STIFF_METHODS}, not {method!r}")
    limits = limits or SolverLimits()
    kwargs = {} if jac is None else {"jac": jac}
    start = time.perf_counter()
    from scipy import integrate as scipy_integrate  # here: a run on the compiled integrator never imports it

    solver = getattr(scipy_integrate, method)(
        fun, 0.0, np.asarray(x0, float), t_stop, rtol=rtol, atol=atol, max_step=max_step, **kwargs
    )
    times, pieces, problem, limited, reported = [0.0], [], None, False, start
    while solver.status == "running":
        try:
            message = solver.step()
        except NUMERICAL_ERRORS as exc:  # e.g. a model evaluated at non-finite states
            problem = f"the step raised {type(exc).__name__}: {exc}"
            break
        if solver.status == "failed":
            problem = message or "the solver failed"
            break
        times.append(solver.t)
        pieces.append(solver.dense_output())
        now = time.perf_counter()
        problem = limits.stopped(len(pieces), now - start) if solver.status == "running" else None
        if problem:
            limited = True
            break
        if on_time and now - reported >= PROGRESS_INTERVAL_S:
            on_time(solver.t)
            reported = now
    wall = time.perf_counter() - start
    success = problem is None
    stats = SolverStats(
        method,
        len(pieces),
        int(solver.nfev),
        int(solver.njev),
        int(solver.nlu),
        wall,
        success,
        "The solver successfully reached the end of the integration interval." if problem is None else problem,
    )
    if not success:
        raise failure(stats, float(solver.t), solver.y, atol, state_names, limited)
    if on_time:
        on_time(solver.t)
    grid = np.asarray(t_eval, float) if t_eval is not None else np.asarray(times)
    return Solution(grid, scipy_integrate.OdeSolution(times, pieces)(grid).T, stats)
