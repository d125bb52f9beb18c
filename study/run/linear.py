"""The closed loop linearized: poles, elastic modes, frequency responses, loci (docs/analysis.md).

Operating points:

* **at rest at a pose** (the home pose, the end of the move): the plant at rest with straight
  links, the reference held at that pose (a ``hold`` trajectory), the observer started by its
  rule; an equilibrium of the loop (xdot = 0 there, checked: :attr:`Linearization.drift`);
* **along the trajectory** at given times [s]: the loop integrated to each time and linearized
  there with the reference moving (the frozen-time linearization; not an equilibrium).

The loop's input is the joint-torque disturbance ``actuator.disturbance[1..3]`` [N m] added to the
controller's command; its outputs here are the elastic displacement ``plant.elastic`` (p - eta)
and the tracking error ``tracking.error`` (p - X_d) [m, m, rad].  The poles are in 1/s; the
frequency of a pole is |lambda| / 2 pi [Hz] and its damping ratio -Re(lambda) / |lambda|.

A pole belongs to the *observer* when the observer's states carry most of its eigenvector (each
state measured in its typical size), as many as it has states; of the plant's poles, those whose eigenvectors move the
platform most elastically (the elastic displacement p - eta against the rigid motion eta, both in
m) are the *elastic modes*, as many as the plant has elastic coordinates (3 per assumed mode), the
others *rigid* (:func:`pole_table`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.definitions.study import ControllerSpec, HoldTrajectorySpec, Study
from pm3rrr.study.systems.linear import Linearization, control_name, damping, linearize
from pm3rrr.study.systems.system import BoundSystem

#: the input and output ports of the loop's linearization
DISTURBANCE = "actuator.disturbance"
LINEAR_OUTPUTS = ("plant.elastic", "tracking.error", "plant.rigid_pose")
POLE_GROUPS = ("rigid", "elastic", "observer")
#: |xdot| at an operating point "at rest" above this (in units of each state's typical size per s)
#: means it is not an equilibrium: a bug, not a result
EQUILIBRIUM_TOLERANCE = 1e-6


class LinearAnalysisError(ValueError):
    """An operating point that is not what it claims (not at rest), or a bad analysis request."""


def held_study(study: Study, pose) -> Study:
    """``study`` with its reference held at ``pose`` [m, m, rad] from t = 0 (the plant starts at rest there)."""
    hold = HoldTrajectorySpec(kind="hold", pose=tuple(float(v) for v in pose), duration_s=study.trajectory.duration_s)
    return study.model_copy(update={"trajectory": hold})


def final_pose(study: Study) -> np.ndarray:
    """Where the study's move ends [m, m, rad] (its start for a hold)."""
    traj = study.trajectory.build()
    return traj.start + traj.displacement


def pose_of(study: Study, where: str) -> np.ndarray:
    """``where`` = "home" (the move's start, the paper's home pose) or "final" (its end)."""
    if where == "home":
        return study.trajectory.build().start
    if where == "final":
        return final_pose(study)
    raise LinearAnalysisError(f"an operating point is 'home' or 'final', not {where!r}")


def loop_at_rest(study: Study, spec: ControllerSpec, pose) -> BoundSystem:
    """The closed loop of ``spec`` with the reference held at ``pose`` and the plant at rest there."""
    return closed_loop_system(held_study(study, pose), spec)


def linearize_at_rest(
    study: Study, spec: ControllerSpec, where: str = "home", loop: BoundSystem | None = None
) -> Linearization:
    """The loop linearized at rest at the home or final pose (an equilibrium, checked).

    ``loop``: a loop of the same structure whose functions (and Jacobian) are already built; only
    its parameter values are replaced (a locus evaluates many values on one build)."""
    bound = loop_at_rest(study, spec, pose_of(study, where))
    if loop is not None:
        bound = BoundSystem(loop.system, bound.values)
    lin = linearize(bound, 0.0, outputs=LINEAR_OUTPUTS)
    residual = np.abs(lin.drift) / bound.system.typical_sizes
    if residual.max() > EQUILIBRIUM_TOLERANCE:
        k = int(np.argmax(residual))
        raise LinearAnalysisError(
            f"{spec.name} at rest at the {where} pose is not an equilibrium: d/dt {bound.system.state_names[k]} = "
            f"{lin.drift[k]:.3g} (a model or controller bug)"
        )
    return lin


def linearize_along(study: Study, spec: ControllerSpec, times_s: Sequence[float]) -> list[Linearization]:
    """The loop linearized at the states it reaches at ``times_s`` [s] along the study's move
    (frozen-time: the reference moves, so these are not equilibria; ``drift`` is xdot there)."""
    from .engine import integrator_of, prepare_variant, solve_loop

    times = np.asarray(sorted({float(t) for t in times_s}))  # each time once (the solver's grid increases)
    if times.size == 0 or times[0] < 0 or times[-1] > study.simulation.t_stop_s:
        raise LinearAnalysisError(f"times must lie in [0, simulation.t_stop_s = {study.simulation.t_stop_s:g}] s")
    loop, _ = prepare_variant(study, spec)
    traj = solve_loop(study, loop, times, integrator_of(study.simulation.method, loop.compiled))
    bound = closed_loop_system(study, spec)
    return [linearize(bound, float(t), x=traj.x[k], outputs=LINEAR_OUTPUTS) for k, t in enumerate(traj.t)]


def observer_states(lin: Linearization, state_names: Sequence[str]) -> np.ndarray:
    """Indices (into the linearization's kept states) of the controller's states (its observer)."""
    return np.array([k for k, j in enumerate(lin.kept) if not state_names[j].startswith("plant.")], int)


@dataclass(frozen=True)
class PoleRow:
    """One pole (of a complex pair: the one with Im >= 0) [1/s], its frequency [Hz], damping ratio
    and the group its eigenvector belongs to (rigid, elastic or observer), with the elastic share
    |elastic| / (|elastic| + |rigid|) of its platform motion."""

    real_1_s: float
    imag_1_s: float
    frequency_hz: float
    damping_ratio: float
    group: str
    elastic_share: float


def _platform_motion(lin: Linearization, port: str, vectors: np.ndarray, radius_m: float) -> np.ndarray:
    """|motion| of output ``port`` (a pose: x, y [m], phi [rad] times ``radius_m``) in each eigenvector [m]."""
    ss = lin.state_space
    rows = [ss.output_labels.index(control_name(f"{port}_{axis}")) for axis in ("x", "y", "phi")]
    motion = ss.C[rows] @ vectors
    motion[2] *= radius_m
    return np.linalg.norm(motion, axis=0)


def pole_table(lin: Linearization, typical: np.ndarray, state_names: Sequence[str], radius_m: float) -> list[PoleRow]:
    """Each pole once (complex pairs by their upper member), sorted by frequency, with its group.

    As many poles as the controller has states (its observer) are the *observer*'s: those whose
    eigenvectors the observer's states carry most (each state in its typical size).  Of the plant's
    2 (3 + 3 n) other poles, the 6 n whose eigenvectors
    have the largest elastic share |p - eta| / (|p - eta| + |eta|) (rotations as the arc at the
    platform radius ``radius_m``; a complex pair shares one value) are the *elastic* modes (3 n
    modes: a pair each, or two real poles where a controller makes one overdamped), the rest
    *rigid*."""
    A = lin.state_space.A
    lam, vec = np.linalg.eig(A)
    scaled = np.abs(vec / typical[lin.kept][:, None]) ** 2
    observer = observer_states(lin, state_names)
    observer_share = scaled[observer].sum(axis=0) / scaled.sum(axis=0) if observer.size else np.zeros(lam.size)
    elastic = _platform_motion(lin, "plant.elastic", vec, radius_m)
    rigid = _platform_motion(lin, "plant.rigid_pose", vec, radius_m)
    share = elastic / np.maximum(elastic + rigid, 1e-300)
    by_observer = sorted(range(lam.size), key=lambda k: (-round(float(observer_share[k]), 9), lam[k].imag))
    plant = sorted(by_observer[observer.size :])
    n_elastic = sum(1 for n in state_names if n.startswith("plant.m"))
    ranked = sorted(plant, key=lambda k: (-round(float(share[k]), 9), lam[k].imag))
    elastic_set = set(ranked[:n_elastic])
    freq, zeta = damping(lam)
    rows = []
    for k in np.argsort(freq, kind="stable"):
        if lam[k].imag < 0:
            continue
        group = "elastic" if k in elastic_set else "rigid" if k in plant else "observer"
        rows.append(
            PoleRow(float(lam[k].real), float(lam[k].imag), float(freq[k]), float(zeta[k]), group, float(share[k]))
        )
    return rows


def max_real_pole(lin: Linearization) -> float:
    """The largest real part of the poles [1/s] (>= 0: the linearized loop is not asymptotically stable)."""
    return float(np.linalg.eigvals(lin.state_space.A).real.max()) if lin.state_space.nstates else -math.inf


def frequency_response(lin: Linearization, frequencies_hz: np.ndarray, output: str) -> np.ndarray:
    """Largest singular value over ``frequencies_hz`` of the response from the three torque
    disturbances [N m] to the translation (x, y) of output port ``output`` [m]: m / (N m)."""
    ss = lin.state_space
    inputs = [control_name(f"{DISTURBANCE}[{i}]") for i in (1, 2, 3)]
    outputs = [control_name(f"{output}_{axis}") for axis in ("x", "y")]
    sub = ss[[ss.output_labels.index(o) for o in outputs], [ss.input_labels.index(i) for i in inputs]]
    s = 2j * np.pi * np.asarray(frequencies_hz, float)
    response = np.array([sub(v) for v in s])  # (n_f, 2, 3)
    return np.linalg.svd(response, compute_uv=False)[:, 0]


# --- loci ------------------------------------------------------------------------------------------


def with_stiffness_scale(study: Study, scale: float) -> Study:
    """The study on links ``scale`` times as stiff (k_s scales, epsilon = epsilon(1) / sqrt(scale));
    the controllers' model follows the plant unless a ``model_mismatch`` pins it."""
    return study.model_copy(update={"plant": study.plant.scaled(stiffness_scale=scale)})


def with_eps1(study: Study, spec: ControllerSpec, eps1: float) -> tuple[Study, ControllerSpec]:
    """``spec`` with the observer's small parameter epsilon_1 = ``eps1`` (paper eq. 39)."""
    changed = spec.model_copy(update={"gains": spec.gains.model_copy(update={"eps1": float(eps1)})})
    controllers = [changed if c.name == spec.name else c for c in study.controllers]
    return study.model_copy(update={"controllers": controllers}), changed


@dataclass
class Locus:
    """Poles against one parameter: ``values``, ``poles`` (one array per value, 1/s), the largest
    real part at each, and ``crossing``: the value between the last stable and the first unstable
    one where the largest real part passes 0 (bisected; None if every value is stable, or the
    first already is not: then ``unstable_throughout``)."""

    parameter: str
    values: list[float]
    poles: list[np.ndarray]
    max_real: list[float]
    crossing: float | None = None
    unstable_throughout: bool = False
    linearizations: list[Linearization] = field(default_factory=list, repr=False)


def _locus(
    parameter: str, values: Sequence[float], evaluate, measure=max_real_pole, log: bool = True, rel_tol: float = 1e-3
) -> Locus:
    """Poles at ``values`` (ordered from the nominal outwards) by ``evaluate(value) -> Linearization``;
    the first value where ``measure(lin) >= 0`` (default: the largest real part of the poles)
    bisected to ``rel_tol``."""
    locus = Locus(parameter, [], [], [])
    for v in values:
        lin = evaluate(v)
        locus.values.append(float(v))
        locus.linearizations.append(lin)
        locus.poles.append(lin.poles)
        locus.max_real.append(measure(lin))
    unstable = [k for k, r in enumerate(locus.max_real) if r >= 0]
    if not unstable:
        return locus
    first = unstable[0]
    if first == 0:
        locus.unstable_throughout = True
        return locus
    good, bad = locus.values[first - 1], locus.values[first]
    while abs(good - bad) > rel_tol * max(abs(good), abs(bad)):
        mid = math.sqrt(good * bad) if log else 0.5 * (good + bad)
        if measure(evaluate(mid)) >= 0:
            bad = mid
        else:
            good = mid
    locus.crossing = bad
    return locus


def stiffness_locus(
    study: Study, spec: ControllerSpec, scales: Sequence[float], where: str = "home", measure=max_real_pole
) -> Locus:
    """Poles at rest at ``where`` against ``plant.stiffness_scale`` (from stiff to soft); ``measure``
    as in :func:`_locus` (:func:`composite_lyapunov_measure` for the paper's test, eq. 67-68)."""
    base = loop_at_rest(study, spec, pose_of(study, where))
    state_names, typical = base.system.state_names, base.system.typical_sizes

    def evaluate(scale: float) -> Linearization:
        return linearize_at_rest(with_stiffness_scale(study, scale), spec, where, base)

    if measure is composite_lyapunov_measure:
        return _locus(
            "plant.stiffness_scale", scales, evaluate, lambda lin: composite_lyapunov_measure(lin, typical, state_names)
        )
    return _locus("plant.stiffness_scale", scales, evaluate, measure)


def eps1_locus(study: Study, spec: ControllerSpec, values: Sequence[float], where: str = "home") -> Locus:
    """Poles at rest at ``where`` against the observer's epsilon_1 (``gains.eps1``)."""
    base = loop_at_rest(study, spec, pose_of(study, where))

    def evaluate(v: float) -> Linearization:
        s, c = with_eps1(study, spec, v)
        return linearize_at_rest(s, c, where, base)

    return _locus("gains.eps1", values, evaluate)


def epsilon_of(study: Study, scale: float = 1.0) -> float:
    """The plant's epsilon = 1 / sqrt(k_s) [SI] at stiffness scale ``scale`` (paper eq. 2)."""
    return float(study.plant.scaled(stiffness_scale=scale).derived().epsilon)


# --- the paper's stability test (eq. 59-69), evaluated on the linearized loop ------------------------


def composite_coupling(lin: Linearization, typical: np.ndarray, state_names: Sequence[str]) -> float:
    """gamma of the paper's composite Lyapunov test (eq. 59-68) on the linearized loop [1].

    The platform pose p and its rate are replaced by the rigid pose eta = FK_rigid(theta) and its
    rate (:func:`rigid_coordinates`); the states, each divided by its typical size, are split into
    the slow block e_s (eta - X_d and its rate: the paper's rigid tracking error, eq. 58) and the
    fast block xi (the elastic coordinates, their rates and the observer).  With A = [[A_ss, A_sf], [A_fs, A_ff]] and
    P_s, P_f solving A_ss' P_s + P_s A_ss = -I and A_ff' P_f + P_f A_ff = -I (eq. 61 and 53 with
    S_s = S_xi = I), V = e_s' P_s e_s + xi' P_f xi (eq. 59) has

        dV/dt <= -|e_s|^2 - |xi|^2 + 2 gamma |e_s| |xi|,   gamma = ||P_s A_sf + A_fs' P_f||_2,

    the form of eq. 67, whose matrix is positive definite (eq. 68) when gamma < 1; the weight of the
    fast block is free (P_xi is any positive definite solution): with V = e_s' P_s e_s +
    alpha xi' P_f xi, gamma = min over alpha of ||P_s A_sf + alpha A_fs' P_f||_2 / sqrt(alpha)
    (alpha on a log grid 1e-12 ... 1e12).  ``inf`` when a
    block is not Hurwitz (no such P: the test cannot be made; bs's undamped elastic block)."""
    from scipy.linalg import solve_continuous_lyapunov

    T = rigid_coordinates(lin, state_names)
    names = [state_names[k] for k in lin.kept]
    A = T @ lin.state_space.A @ np.linalg.inv(T)
    scale = typical[lin.kept]
    A = A * scale[None, :] / scale[:, None]
    slow = [k for k, n in enumerate(names) if n.startswith("plant.") and not n.startswith("plant.m")]
    fast = [k for k in range(len(names)) if k not in slow]
    blocks = {}
    for name, idx in (("s", slow), ("f", fast)):
        block = A[np.ix_(idx, idx)]
        if np.linalg.eigvals(block).real.max() >= 0:
            return math.inf
        with warnings.catch_warnings():  # a block near the imaginary axis: scipy perturbs and says so
            warnings.simplefilter("ignore", RuntimeWarning)
            blocks[name] = solve_continuous_lyapunov(block.T, -np.eye(len(idx)))
    x_part = blocks["s"] @ A[np.ix_(slow, fast)]
    y_part = A[np.ix_(fast, slow)].T @ blocks["f"]
    # V = e' P_s e + alpha xi' P_f xi for the best alpha > 0: dV/dt <= -|e|^2 - alpha |xi|^2 +
    # 2 ||X + alpha Y|| |e| |xi|, negative definite when ||X + alpha Y||^2 < alpha
    alphas = np.logspace(-12, 12, 241)
    ratios = [np.linalg.norm(x_part + a * y_part, 2) / math.sqrt(a) for a in alphas]
    return float(min(ratios))


def rigid_coordinates(lin: Linearization, state_names: Sequence[str]) -> np.ndarray:
    """T with z = T x: the loop's states with the platform pose p and its rate replaced by the rigid
    pose eta and its rate (d eta = (d eta/d q) dq, d eta' = (d eta/d q) dq' at rest; eta's rows of
    C), the elastic coordinates and the observer's states kept."""
    ss = lin.state_space
    names = [state_names[k] for k in lin.kept]
    plant = [k for k, n in enumerate(names) if n.startswith("plant.")]
    n_q = len(plant) // 2  # the plant's states are q = (p, a), then their rates
    rows = [ss.output_labels.index(control_name(f"plant.rigid_pose_{a}")) for a in ("x", "y", "phi")]
    d_eta = ss.C[rows][:, plant[:n_q]]  # d eta / d q (eta depends on the positions only)
    T = np.eye(len(names))
    for axis in range(3):
        T[plant[axis], plant[:n_q]] = d_eta[axis]
        T[plant[n_q + axis], plant[n_q:]] = d_eta[axis]
    return T


def composite_lyapunov_measure(lin: Linearization, typical: np.ndarray, state_names: Sequence[str]) -> float:
    """gamma - 1 (:func:`composite_coupling`): >= 0 where the paper's test no longer proves stability."""
    return composite_coupling(lin, typical, state_names) - 1.0
