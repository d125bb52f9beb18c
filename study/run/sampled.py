"""The sampled-data loop linearized exactly: z-plane poles, equivalent s-plane poles, the lowest
stable sample rate (docs/analysis.md).

The loop of a study with an ``implementation:`` section (the plant and the anti-alias filters in
continuous time, the controller on the board, :mod:`~pm3rrr.study.control.digital`) is linearized
at rest at a pose (the reference held there, the plant at rest with straight links) as the map
from just before one sample instant to just before the next (:func:`~..systems.discrete.discretize`):
the board's update differentiated as the board runs it (samples, the law with the observer's
estimate, the limit and the delay, the observer's step, the velocity filter), then the plant's
flow over the period with the torque held through the drives' current loop (an exact block
exponential).  The board's quantizers, its gauge noise and bias are left out (the encoder's and
the ADC's steps, the noise and the bias set to zero; a quantizer's derivative is zero almost
everywhere, so it cannot be linearized); a Kalman observer keeps the gain designed for the
board's stated noise.  The torque limit does not act at rest.

The eigenvalues z of the map are the loop's poles in the z-plane (|z| < 1: asymptotically stable);
s = ln(z) / T is each one's equivalent s-plane pole.  The lowest stable rate is found on the
eigenvalues alone: the spectral radius on a log grid of rates, each change of stability between two
grid rates bisected (stability need not be monotone in the rate).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pm3rrr.study.control.board import BOARD_PARAMETERS, DRIVE_LAG, board_parameter_values
from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.control.variants import ControllerStructure
from pm3rrr.study.definitions.study import ControllerSpec, Study
from pm3rrr.study.systems.derived import jacobian_function
from pm3rrr.study.systems.discrete import (
    DiscreteLinearization,
    discretize,
    equivalent_poles,
    memory_cells,
    sampled_jacobians,
)
from pm3rrr.study.systems.linear import damping
from pm3rrr.study.systems.system import BoundSystem

from .linear import LinearAnalysisError, held_study, pose_of

BOARD_PART = "controller"
#: the board's numbers the linearization sets to zero: what is not linear (quantizers, noise) and the
#: bias (an offset that would move the equilibrium)
NONLINEAR_BOARD_PARAMETERS = (
    "board_encoder_step_rad",
    "board_adc_step_per_m",
    "board_gauge_noise_rms_per_m",
    "board_gauge_bias_per_m",
)
#: the rates the lowest stable rate is searched over [Hz], and the grid's density
RATE_RANGE_HZ = (100.0, 1.0e6)
RATES_PER_DECADE = 8
RATE_REL_TOL = 1e-3  # bisection of a crossing to 0.1 %
EQUILIBRIUM_TOLERANCE = 1e-9  # the memory's fixed point, in units of each cell's typical size
NEWTON_ITERATIONS = 8


def with_rate(study: Study, rate_hz: float) -> Study:
    """``study`` with its board at ``rate_hz`` (everything else as written)."""
    board = study.implementation
    assert board is not None
    return study.model_copy(update={"implementation": board.model_copy(update={"sample_rate_hz": float(rate_hz)})})


def with_discretization(study: Study, spec: ControllerSpec, method: str) -> tuple[Study, ControllerSpec]:
    """``spec`` with its observer discretized by ``method`` (euler, zoh, tustin, kalman)."""
    changed = spec.model_copy(update={"observer_discretization": method})
    controllers = [changed if c.name == spec.name else c for c in study.controllers]
    return study.model_copy(update={"controllers": controllers}), changed


@dataclass
class SampledLoop:
    """The sampled loop of one variant at rest at a pose, built once and evaluated at many rates."""

    study: Study
    spec: ControllerSpec
    where: str
    bound: BoundSystem

    @classmethod
    def at_rest(cls, study: Study, spec: ControllerSpec, where: str = "home") -> SampledLoop:
        if study.implementation is None:
            raise LinearAnalysisError(f"{spec.name}: a sampled loop needs the study's implementation: section")
        return cls(study, spec, where, closed_loop_system(held_study(study, pose_of(study, where)), spec))

    @property
    def system(self):
        return self.bound.system

    def like(self, study: Study, spec: ControllerSpec) -> SampledLoop:
        """The same loop (built once: its functions and Jacobians) with the values of ``spec`` on
        ``study`` (another plant, gains or board numbers of the same structure)."""
        values = closed_loop_system(held_study(study, pose_of(study, self.where)), spec).values
        return SampledLoop(study, spec, self.where, BoundSystem(self.system, values))

    def values_at(self, rate_hz: float, study: Study | None = None, spec: ControllerSpec | None = None) -> np.ndarray:
        """The loop's parameter values with the board at ``rate_hz`` (its observer discretized for
        that period, its velocity filter's pole mapped) and its nonlinear numbers off."""
        study = with_rate(study or self.study, rate_hz)
        spec = spec or self.spec
        assert study.implementation is not None
        board = board_parameter_values(study, spec, study.implementation)
        first = self.system.parameter_index(f"{BOARD_PART}.{BOARD_PARAMETERS[0].name}")
        values = self.bound.values.copy()
        values[first : first + len(board)] = board
        for name in NONLINEAR_BOARD_PARAMETERS:
            values[self.system.parameter_index(f"{BOARD_PART}.{name}")] = 0.0
        return values

    def equilibrium(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x*, d*) at rest at t = 0: the plant at rest at the pose, the memory the fixed point of
        the board's update with the drives' torque at its command (Newton on the cells that the
        update moves; checked: the update leaves d* and the flow x* where they are)."""
        system = self.system
        bound = BoundSystem(system, values)
        x0, d0 = bound.initial_state(0.0)
        update = system.functions["update"]
        u = np.zeros(system.n_inputs)
        d = np.array(update(0.0, x0, u, values, d0), float).ravel()  # the first instant: started, the rule
        lag = DRIVE_LAG.prefixed(BOARD_PART)
        start, target = memory_cells(system, lag.start), memory_cells(system, lag.target)
        settle = np.eye(system.n_memory)  # at rest the drives' torque has reached the command
        settle[start] = settle[target]
        typical = np.array([s.typical for s in system.memory])
        jac = sampled_jacobians(system)
        # the cells the update moves linearly (a noise stream's generator is not, and drives nothing)
        moving = [k for k in range(system.n_memory) if "noise_stream" not in system.memory[k].name]
        for _ in range(NEWTON_ITERATIONS):
            residual = settle @ np.array(update(0.0, x0, u, values, d), float).ravel() - d
            if np.abs(residual[moving] / typical[moving]).max() < EQUILIBRIUM_TOLERANCE:
                break
            u_d = settle @ np.asarray(jac(0.0, x0, u, values, d)[4], float)
            step = np.linalg.lstsq((u_d - np.eye(system.n_memory))[np.ix_(moving, moving)], -residual[moving])[0]
            d[moving] += step
        else:
            raise LinearAnalysisError(f"{self.spec.name}: the board's memory has no fixed point at rest")
        drift = np.array(system.functions["dynamics"](0.0, x0, u, values, d)[0], float).ravel()
        if np.abs(drift / system.typical_sizes).max() > 1e-6:
            k = int(np.argmax(np.abs(drift / system.typical_sizes)))
            raise LinearAnalysisError(
                f"{self.spec.name} on the board at rest at the {self.where} pose is not an equilibrium: "
                f"d/dt {system.state_names[k]} = {drift[k]:.3g}"
            )
        return x0, d

    def discretized(
        self, rate_hz: float, study: Study | None = None, spec: ControllerSpec | None = None
    ) -> DiscreteLinearization:
        """The one-period map at ``rate_hz`` (default board: the study's)."""
        values = self.values_at(rate_hz, study, spec)
        x, d = self.equilibrium(values)
        core = [k for k, n in enumerate(self.system.state_names) if n.startswith("plant.")]
        return discretize(
            BoundSystem(self.system, values),
            0.0,
            x,
            d,
            1.0 / rate_hz,
            [DRIVE_LAG.prefixed(BOARD_PART)],
            core,
            sampled_jacobians(self.system),
        )


# --- the poles --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SampledPole:
    """One eigenvalue z of the map (of a complex pair: Im z >= 0), its equivalent s-plane pole
    s = ln z / T [1/s] with frequency |s| / 2 pi [Hz] and damping ratio -Re s / |s|, and the group
    its eigenvector belongs to: rigid, elastic (the plant's), observer or board (filters, delay,
    drives, the velocity estimate)."""

    z_real: float
    z_imag: float
    magnitude: float
    s_real_1_s: float
    s_imag_1_s: float
    frequency_hz: float
    damping_ratio: float
    group: str


def sampled_pole_table(loop: SampledLoop, lin: DiscreteLinearization) -> list[SampledPole]:
    """Each eigenvalue once, sorted by equivalent frequency, with its group: the plant's poles are the
    2 (3 + 3 n) whose eigenvectors the plant's states carry most (each entry in its typical size),
    of which the 6 n with the largest elastic share of the platform's motion are elastic; of the
    others, those the observer's memory (``board_z``) carries most, as many as it has cells kept,
    are the observer's, the rest the board's."""
    system = loop.system
    typical_all = np.concatenate([system.typical_sizes, [s.typical for s in system.memory]])
    typical = typical_all[lin.kept]
    lam, vec = np.linalg.eig(lin.phi)
    scaled = np.abs(vec / typical[:, None]) ** 2
    plant = np.array([n.startswith("plant.") for n in lin.names])
    observer = np.array([".board_z_" in n for n in lin.names])
    plant_share = scaled[plant].sum(axis=0) / scaled.sum(axis=0)
    observer_share = scaled[observer].sum(axis=0) / scaled.sum(axis=0)
    n_plant, n_observer = int(plant.sum()), int(observer.sum())
    by_plant = sorted(range(lam.size), key=lambda k: -plant_share[k])
    plant_poles = set(by_plant[:n_plant])
    rest = sorted(by_plant[n_plant:], key=lambda k: -observer_share[k])
    observer_poles = set(rest[:n_observer])
    # the platform's motion in each eigenvector: elastic p - eta against the rigid eta (rotations as arcs)
    ports = ("plant.elastic", "plant.rigid_pose")
    c = np.asarray(jacobian_function(system, ports)(0.0, *_point(loop, lin))[2], float)
    n_x = system.n_states
    states = [k for k in lin.kept if k < n_x]
    rows = np.zeros((6, lin.kept.size))
    rows[:, : len(states)] = c[:, states]
    motion = rows @ vec
    radius = loop.study.plant.platform_radius_m
    motion[[2, 5]] *= radius
    elastic, rigid = np.linalg.norm(motion[:3], axis=0), np.linalg.norm(motion[3:], axis=0)
    share = elastic / np.maximum(elastic + rigid, 1e-300)
    n_elastic = 2 * sum(1 for n in system.state_names if n.startswith("plant.m") and "dot" not in n)
    ranked = sorted(plant_poles, key=lambda k: (-round(float(share[k]), 9), lam[k].imag))
    elastic_set = set(ranked[:n_elastic])
    s = equivalent_poles(lam, lin.period_s)
    finite = np.where(np.isfinite(s), s, -np.inf + 0j)
    freq, zeta = damping(np.where(np.isfinite(finite), finite, 0.0))
    rows_out = []
    for k in np.argsort(np.where(np.isfinite(s.real), freq, np.inf), kind="stable"):
        if lam[k].imag < 0:
            continue
        group = (
            ("elastic" if k in elastic_set else "rigid")
            if k in plant_poles
            else "observer"
            if k in observer_poles
            else "board"
        )
        rows_out.append(
            SampledPole(
                float(lam[k].real),
                float(lam[k].imag),
                float(abs(lam[k])),
                float(s[k].real),
                float(s[k].imag),
                float(freq[k]) if np.isfinite(s[k].real) else math.inf,
                float(zeta[k]) if np.isfinite(s[k].real) else 1.0,
                group,
            )
        )
    return rows_out


def _point(loop: SampledLoop, lin: DiscreteLinearization):
    """(x, u, p, d) of the equilibrium a linearization was taken at (for the output Jacobian)."""
    values = loop.values_at(1.0 / lin.period_s)
    x, d = loop.equilibrium(values)
    return x, np.zeros(loop.system.n_inputs), values, d


# --- the lowest stable rate ------------------------------------------------------------------------


@dataclass
class RateScan:
    """The spectral radius against the sample rate: ``rates_hz`` and ``radius`` on the grid, the
    bisected ``crossings_hz`` (each where the loop changes between stable and unstable), the
    ``stable_intervals`` [Hz] over the scanned range and the ``lowest_stable_hz``: the rate above
    which the loop is stable throughout the range (None: unstable at the top of the range)."""

    rates_hz: list[float]
    radius: list[float]
    crossings_hz: list[float]
    stable_intervals: list[tuple[float, float]]
    lowest_stable_hz: float | None
    evaluations: int


def rate_grid(low_hz: float = RATE_RANGE_HZ[0], high_hz: float = RATE_RANGE_HZ[1]) -> np.ndarray:
    decades = math.log10(high_hz / low_hz)
    return np.logspace(math.log10(low_hz), math.log10(high_hz), int(round(decades * RATES_PER_DECADE)) + 1)


def scan_rates(radius_at, rates_hz: Sequence[float] | np.ndarray, rel_tol: float = RATE_REL_TOL) -> RateScan:
    """Stability on the grid ``rates_hz`` (ascending) by ``radius_at(rate) -> spectral radius``,
    every change bisected (geometric midpoints) to ``rel_tol``."""
    rates = [float(r) for r in rates_hz]
    radius = [radius_at(r) for r in rates]
    evaluations = len(rates)
    stable = [r < 1.0 for r in radius]
    crossings = []
    for k in range(len(rates) - 1):
        if stable[k] == stable[k + 1]:
            continue
        lo, hi = rates[k], rates[k + 1]
        lo_stable = stable[k]
        while hi - lo > rel_tol * hi:
            mid = math.sqrt(lo * hi)
            evaluations += 1
            if (radius_at(mid) < 1.0) == lo_stable:
                lo = mid
            else:
                hi = mid
        crossings.append(math.sqrt(lo * hi))
    intervals, start = [], rates[0] if stable[0] else None
    for c in crossings:
        if start is None:
            start = c
        else:
            intervals.append((start, c))
            start = None
    if start is not None:
        intervals.append((start, rates[-1]))
    lowest = intervals[-1][0] if intervals and stable[-1] else None
    return RateScan(rates, radius, crossings, intervals, lowest, evaluations)


def lowest_stable_rate(
    loop: SampledLoop, spec: ControllerSpec | None = None, study: Study | None = None, rates_hz=None
) -> RateScan:
    """:func:`scan_rates` of ``loop`` (its variant, or ``spec`` of ``study``: another discretization
    on the same compiled structure) over :func:`rate_grid`."""
    grid = rate_grid() if rates_hz is None else rates_hz
    return scan_rates(lambda r: loop.discretized(r, study, spec).spectral_radius, grid)


def discretizations_of(spec: ControllerSpec, study: Study) -> list[str]:
    """The observer discretizations a variant can be run with on the study's board: none to vary for
    a kind without an observer; kalman only with noisy gauges."""
    structure = ControllerStructure.of(spec)
    if not (structure.parts.fast_control and structure.observer):
        return ["–"]
    board = study.implementation
    assert board is not None
    methods = ["euler", "zoh", "tustin"]
    if board.measurement_variance_per_m2() > 0:
        methods.append("kalman")
    return methods
