"""Run controller variants of a study: load the closed-loop system, integrate, sample (SPEC 8).

``run_variant`` returns a :class:`VariantRun` holding the time series (columns of
:mod:`~pm3rrr.study.run.columns`) and the solver statistics; a solver failure marks
that run failed (with the time and the diverging states) without touching the
others.  The closed loop's functions come from :mod:`~pm3rrr.study.systems.cache`
(built once per structure, cached on disk); every number of the study enters as a
parameter.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import pandas as pd

from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.control.variants import ControllerStructure
from pm3rrr.study.definitions.study import ControllerSpec, Study
from pm3rrr.study.model.kinematics import Kinematics, KinematicsError, wrap_angle
from pm3rrr.study.systems.compiler import LoadedFunctions, load_functions
from pm3rrr.study.systems.native import METHOD as NATIVE_METHOD
from pm3rrr.study.systems.native import available as native_available
from pm3rrr.study.systems.native import integrate_compiled
from pm3rrr.study.systems.solver import SolverFailure, SolverStats, integrate
from pm3rrr.study.systems.system import BoundSystem, System, numeric_initial_state

from . import columns as C


@dataclass
class VariantRun:
    name: str
    spec: ControllerSpec
    status: str  # "ok" | "failed"
    timeseries: pd.DataFrame | None
    stats: SolverStats | None
    build_time_s: float
    error: str | None = None
    failed_at_s: float | None = None
    compiled: bool = False  # the right-hand side and the sampling ran compiled C (else CasADi's virtual machine)
    evaluation: str = ""  # how the run was integrated and evaluated: see :func:`evaluation`


#: threads that evaluate the outputs along a run (CasADi's map; the samples are independent)
SAMPLING_THREADS = max(1, min(4, os.cpu_count() or 1))


class _BufferedCall:
    """``fn(t, x, u, p)``'s first output as a dense array, called through CasADi's buffer interface:
    the inputs and outputs are bound once to numpy arrays, so a call converts nothing (the solver
    calls the right-hand side thousands of times; the conversions cost more than bs's arithmetic)."""

    def __init__(self, fn: ca.Function, n_x: int, u: np.ndarray, params: np.ndarray, memory: np.ndarray):
        if not all(fn.sparsity_out(i).is_dense() for i in range(fn.n_out())):
            args = fn.mx_in()
            fn = ca.Function(fn.name() + "_dense", args, [ca.densify(o) for o in fn.call(args)])
        self.name = fn.name()
        self._t, self._x = np.zeros(1), np.zeros(n_x)
        self._inputs = [self._t, self._x, np.array(u, float), np.array(params, float), np.array(memory, float)]
        self._outputs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._shape = fn.size_out(0)
        self._buffer, self._evaluate = fn.buffer()
        for i, arr in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(arr))  # type: ignore[arg-type]  # numpy arrays are buffers
        for i, arr in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(arr))  # type: ignore[arg-type]

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        self._t[0] = t
        self._x[:] = x
        self._evaluate()
        out = self._outputs[0]
        return out.copy() if self._shape[1] == 1 else out.reshape(self._shape, order="F").copy()


def evaluation(method: str, compiled: bool) -> str:
    """How a run is integrated and evaluated, as recorded in runs.parquet and the manifests:
    ``radau5/compiled`` (the compiled integrator on the compiled loop), ``<scipy method>/compiled``
    (scipy stepping, the compiled right-hand side) or ``<scipy method>/interpreted`` (CasADi's
    virtual machine)."""
    return f"{method}/{'compiled' if compiled else 'interpreted'}"


def integrator_of(method: str, compiled: bool) -> str:
    """The integrator a study's ``simulation.method`` gets: radau5 runs on compiled loops only (and
    where its own library builds); otherwise scipy's Radau, the same method stepped from Python."""
    return "Radau" if method == NATIVE_METHOD and not (compiled and native_available()) else method


class LoopEvaluator:
    """Numeric views of a closed-loop system with its parameter values bound (its inputs, the torque
    disturbance, held at zero).  A loop with memory (a sampled loop) is integrated by the compiled
    integrator only; ``derivative`` and ``jacobian`` (scipy's) see memoryless loops."""

    def __init__(self, loop: BoundSystem, loaded: LoadedFunctions):
        system = loop.system
        self.system = system
        self.params = loop.values
        self.compiled = loaded.compiled
        self.native = loaded.native  # the compiled library's functions, for the compiled integrator
        self._dynamics = loaded.functions["dynamics"]  # (xdot, every output): sampling
        self._u, self._d = np.zeros(system.n_inputs), np.zeros(system.n_memory)
        self._functions = loaded.functions

    @cached_property
    def derivative(self) -> _BufferedCall:
        """xdot(t, y) [the states' units per s]: scipy's right-hand side (memoryless loops)"""
        return self._buffered("derivative")

    @cached_property
    def jacobian(self) -> _BufferedCall:
        """d xdot / d x at (t, y), dense: scipy's Jacobian (memoryless loops; the compiled
        integrator makes its own, so a run on the compiled loop never builds this one)"""
        return self._buffered("state_jacobian")

    def _buffered(self, name: str) -> _BufferedCall:
        if self.system.n_memory:
            raise ValueError(f"{self.system.name} has memory: only the compiled integrator runs it")
        return _BufferedCall(self._functions[name], self.system.n_states, self._u, self.params, self._d)

    def outputs(self, t: float, y: np.ndarray) -> dict[str, np.ndarray]:
        """Output ports at one state."""
        return {
            k: v.ravel()
            for k, v in self.system.split_outputs(self._dynamics(t, y, self._u, self.params, self._d)[1]).items()
        }

    def initial_state(self, t0: float = 0.0) -> np.ndarray:
        """The loop's start by its parts' initial rules (the plant at rest at its initial pose, the
        observer from the gauges), evaluated with this loop's (compiled) functions."""
        return self.initial_state_and_memory(t0)[0]

    def initial_state_and_memory(self, t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(x0, d0) by the initial rules."""
        return numeric_initial_state(self.system, t0, self.params, self._dynamics)

    def outputs_along(
        self, times: np.ndarray, states: np.ndarray, memory: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """Output ports along a run (``memory`` (n, n_d) beside the states), one mapped call: port ->
        (n, size) array."""
        n = len(times)
        mapped = _mapped(self._dynamics, n)
        args = [
            np.ascontiguousarray(times, float),
            np.ascontiguousarray(states, float),
            np.zeros((n, self.system.n_inputs)),
            self.params,
            np.zeros((n, self.system.n_memory)) if memory is None else np.ascontiguousarray(memory, float),
        ]
        if all(mapped.sparsity_out(i).is_dense() for i in range(mapped.n_out())):
            # column-major (size, n) in CasADi is row-major (n, size) here: the arrays are its buffers
            out = [np.empty((n, mapped.nnz_out(i) // n)) for i in range(mapped.n_out())]
            buffer, evaluate = mapped.buffer()
            for i, arr in enumerate(args):
                buffer.set_arg(i, memoryview(arr))  # type: ignore[arg-type]  # numpy arrays are buffers
            for i, arr in enumerate(out):
                buffer.set_res(i, memoryview(arr))  # type: ignore[arg-type]
            evaluate()
            y = np.ascontiguousarray(out[1].T)  # (n_outputs, n) as CasADi gives it: the same sums after
        else:
            y = np.asarray(mapped(*[a.T if a.ndim == 2 else a for a in args])[1])
        return {k: v.T for k, v in self.system.split_outputs(y).items()}


#: at most this many mapped functions are kept (a sweep's runs of one loop share one)
MAX_MAPPED = 16
_MAPPED: dict[tuple[int, int, int], tuple[ca.Function, ca.Function]] = {}


def _mapped(fn: ca.Function, n: int) -> ca.Function:
    """``fn(t, x, u, p, d)`` mapped over ``n`` samples in :data:`SAMPLING_THREADS` threads, ``p``
    shared by all; made once per function and sample count."""
    key = (id(fn), n, SAMPLING_THREADS)
    hit = _MAPPED.get(key)
    if hit is None or hit[0] is not fn:
        if len(_MAPPED) >= MAX_MAPPED:
            _MAPPED.clear()
        threaded = fn.map(n, "thread", SAMPLING_THREADS)
        t, x, u, p, d = (
            ca.MX.sym(fn.name_in(i), threaded.sparsity_in(i) if i != 3 else fn.sparsity_in(i)) for i in range(5)
        )
        along = ca.Function(f"{fn.name()}_along", [t, x, u, p, d], threaded(t, x, u, ca.repmat(p, 1, n), d))
        hit = _MAPPED[key] = (fn, along)
    return hit[1]


def check_rigid_poses(kinematics: Kinematics, eta: np.ndarray, theta: np.ndarray, tol: float = 1e-9) -> None:
    """The ground-truth eta along a run must solve IK_rigid(eta) = theta and be regular."""
    theta_ik, cosine = kinematics.inverse_rigid_along(eta)
    residual = np.abs(wrap_angle(theta_ik - theta)).max(axis=1)
    bad = np.flatnonzero(~(residual < tol) | np.any(np.abs(cosine) > 1.0, axis=1))
    if bad.size:
        k = int(bad[0])
        raise KinematicsError(
            f"rigid forward kinematics failed at sample {k} (theta={theta[k]} rad; IK residual {residual[k]:.3g} rad)"
        )
    cond = kinematics.condition_numbers_along(eta)
    worst = int(np.argmax(np.nan_to_num(cond, nan=np.inf)))
    if not cond[worst] <= kinematics.condition_limit:
        kinematics.check_pose(eta[worst])  # raises with the pose and the limit


def sample_timeseries(
    loop: LoopEvaluator,
    kinematics: Kinematics,
    spec: ControllerSpec,
    times: np.ndarray,
    states: np.ndarray,
    memory: np.ndarray | None = None,
) -> pd.DataFrame:
    """Turn closed-loop states (and memory) on the output grid into the study's time-series table."""
    out = loop.outputs_along(times, states, memory)
    check_rigid_poses(kinematics, out["plant.rigid_pose"], out["plant.theta"])
    return C.timeseries_frame(spec.name, times, out, ControllerStructure.of(spec).parts.fast_control)


#: the plants' kinematics by their geometry (a Monte Carlo's plants differ in masses, not in geometry)
_KINEMATICS: dict[tuple, Kinematics] = {}


def plant_kinematics(study: Study) -> Kinematics:
    """The numeric kinematics of the study's plant with its condition limit, made once per geometry."""
    d = study.plant.derived()
    key = tuple(
        np.asarray(v, float).tobytes()
        for v in (d.base_joints_m, d.platform_joints_m, d.sigma, d.l1_m, d.l2_m, d.tip_shape_m2, d.platform_radius_m)
    ) + (study.condition_limit,)
    if key not in _KINEMATICS:
        if len(_KINEMATICS) >= MAX_MAPPED:
            _KINEMATICS.clear()
        _KINEMATICS[key] = Kinematics(d, condition_limit=study.condition_limit)
    return _KINEMATICS[key]


def absolute_tolerances(study: Study, system: System) -> np.ndarray:
    """atol per closed-loop state, scaled to each state's typical size (SPEC 8)."""
    return study.simulation.atol_scale * system.typical_sizes


def prepare_variant(
    study: Study, spec: ControllerSpec, compiled: bool = True, sample_period_s: float | None = None
) -> tuple[LoopEvaluator, float]:
    """The closed loop of ``spec`` with the study's numbers bound, and its build/load time [s].

    ``compiled``: evaluate the right-hand side by its compiled library when the cache has one;
    ``sample_period_s``: the controller on a board, sampled with this period [s]
    (:mod:`~pm3rrr.study.control.digital`)."""
    loop = closed_loop_system(study, spec, sample_period_s)
    loaded = load_functions(loop.system, compiled)
    return LoopEvaluator(loop, loaded), loaded.seconds


def run_variant(
    study: Study,
    spec: ControllerSpec,
    *,
    on_time: Callable[[float], None] | None = None,
    compiled: bool = True,
    sample_period_s: float | None = None,
) -> VariantRun:
    """Build (or load) and integrate one controller variant on the study's plant.

    ``on_time(t)`` is called now and then with the simulated time [s] reached; ``compiled`` as in
    :func:`prepare_variant`; ``sample_period_s``: the controller on a board, sampled with this
    period [s] with ideal sensors, whatever the study's ``implementation:`` says (a sampled run needs
    the compiled loop: radau5 updates its memory at the instants)."""
    loop, build = prepare_variant(study, spec, compiled, sample_period_s)
    if sample_period_s is None and study.implementation is not None:
        sample_period_s = study.implementation.sample_period_s
    if sample_period_s is not None and not (loop.native and native_available()):
        raise ValueError(
            f"a sampled run of {spec.name} (the study's implementation: section) needs its compiled loop "
            "and the compiled integrator: run `pm3rrr compile` (needs gcc) first, or `pm3rrr run --compile`"
        )
    kinematics = plant_kinematics(study)
    times = study.output_times()
    sim = study.simulation

    method = integrator_of(sim.method, loop.compiled)
    how = evaluation(method, loop.compiled)
    if method != NATIVE_METHOD:  # scipy's right-hand side and Jacobian, assembled in the build's time
        start = time.perf_counter()
        _ = (loop.derivative, loop.jacobian)
        build += time.perf_counter() - start
    try:
        kinematics.check_pose(study.trajectory.build().start)
        traj = solve_loop(study, loop, times, method, on_time, sample_period_s)
        frame = sample_timeseries(loop, kinematics, spec, traj.t, traj.x, getattr(traj, "d", None))
    except SolverFailure as exc:
        return VariantRun(spec.name, spec, "failed", None, exc.stats, build, str(exc), exc.t_fail_s, loop.compiled, how)
    except KinematicsError as exc:
        return VariantRun(
            spec.name,
            spec,
            "failed",
            None,
            None,
            build,
            f"the platform left the workspace: {exc}",
            compiled=loop.compiled,
            evaluation=how,
        )
    return VariantRun(spec.name, spec, "ok", frame, traj.stats, build, compiled=loop.compiled, evaluation=how)


def solve_loop(
    study: Study,
    loop: LoopEvaluator,
    times: np.ndarray,
    method: str,
    on_time: Callable[[float], None] | None = None,
    sample_period_s: float | None = None,
):
    """Integrate the loop from its initial rule over the study's horizon with ``method`` (radau5:
    the compiled integrator; else scipy's); the solution holds ``t``, ``x`` and ``stats`` (and, for
    a sampled loop, ``d``: the held memory)."""
    sim = study.simulation
    y0, d0 = loop.initial_state_and_memory()
    # the output grid's last instant may round past t_stop (0.06 -> 0.060000000000000005): integrate to it
    t_stop = max(sim.t_stop_s, float(times[-1])) if len(times) else sim.t_stop_s
    common = {
        "t_eval": times,
        "rtol": sim.rtol,
        "atol": absolute_tolerances(study, loop.system),
        "state_names": loop.system.state_names,
        "limits": study.limits.solver_limits(),
        "on_time": on_time,
    }
    if method == NATIVE_METHOD:
        return integrate_compiled(
            loop.native["dynamics"],
            y0,
            t_stop,
            params=loop.params,
            nominal=loop.system.typical_sizes,
            n_inputs=loop.system.n_inputs,
            update=loop.native.get("update"),
            d0=d0,
            sample_period_s=sample_period_s or 0.0,
            **common,
        )
    return integrate(loop.derivative, loop.jacobian, y0, t_stop, method=method, **common)
