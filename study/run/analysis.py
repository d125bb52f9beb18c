"""The linear analysis of a study's variants as plain data (`pm3rrr analyze`, docs/analysis.md).

For each variant, at the home pose at rest (:mod:`.linear`): the closed-loop poles [1/s] with their
frequency [Hz], damping ratio and group (rigid, elastic, observer); the largest real part there
and at the final pose; the frequency responses from the joint-torque disturbance [N m] to the
elastic displacement and to the tracking error (largest singular value over x, y [m/(N m)]); the
largest real part of the poles against the stiffness scale (epsilon = epsilon(1) / sqrt(scale))
and, for the kinds with an observer, against epsilon_1, each with the value where a pole first
crosses into the right half-plane (at the home and the final pose); and the paper's composite
Lyapunov test (eq. 67-68) evaluated on the same linearizations (:func:`~.linear.composite_coupling`).

For a study with an ``implementation:`` section, that continuous analysis is of the loop without
the board (a Kalman variant has no continuous form and is left out of it), and ``sampled`` holds
the sampled-data loop's (:mod:`.sampled`): per variant, at the home and the final pose at the
board's rate, the z-plane eigenvalues with their equivalent s-plane poles and the spectral
radius, and per observer discretization the lowest rate at which the linearized sampled loop is
stable (at the final pose for the variant's own discretization).  Every number is SI.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.control.variants import ControllerStructure
from pm3rrr.study.definitions.study import Study

from . import linear as L
from . import sampled as S

MIN_POINTS, MAX_POINTS = 5, 200  # values of a locus (`--points`)
DEFAULT_POINTS = 25
MAX_TIMES = 100  # operating points along the move (`--at`)
#: the locus of the stiffness scale runs from the study's value down by this factor (epsilon x 10)
STIFFNESS_SPAN = 100.0
#: the locus of epsilon_1 runs from the variant's value up by this factor (the observer 1000 x slower)
EPS1_SPAN = 1000.0
FREQUENCIES_HZ = np.logspace(-1.0, 4.0, 251)  # 0.1 Hz ... 10 kHz: the elastic modes and the observer


def _poles(lin: L.Linearization, bound, radius_m: float) -> list[dict]:
    rows = L.pole_table(lin, bound.system.typical_sizes, bound.system.state_names, radius_m)
    return [r.__dict__ for r in rows]


def _locus_data(locus: L.Locus, epsilon_of) -> dict:
    return {
        "parameter": locus.parameter,
        "values": locus.values,
        "max_real_1_s": locus.max_real,
        "poles": [[[float(p.real), float(p.imag)] for p in poles] for poles in locus.poles],
        "crossing": locus.crossing,
        "crossing_epsilon": epsilon_of(locus.crossing) if locus.crossing is not None else None,
        "unstable_throughout": locus.unstable_throughout,
    }


def composite_test(study: Study, locus: L.Locus, bound) -> dict:
    """The paper's test (eq. 67-68) on the linearizations of a stiffness locus: gamma at each scale
    (None where a block is not Hurwitz) and the softest scale from the nominal on where gamma < 1
    still holds (None: it holds at none)."""
    scales = locus.values
    gammas = [
        L.composite_coupling(lin, bound.system.typical_sizes, bound.system.state_names)
        for lin in locus.linearizations[: len(scales)]
    ]
    holds = [g < 1.0 for g in gammas]
    last = None
    for s, ok in zip(scales, holds):
        if not ok:
            break
        last = s
    return {
        "gamma": [g if math.isfinite(g) else None for g in gammas],
        "holds_at_nominal": bool(holds[0]),
        "softest_scale_proven": last,
        "epsilon_max": L.epsilon_of(study, last) if last is not None else None,
    }


def along_trajectory(study: Study, name: str, times_s: list[float]) -> list[dict]:
    """The loop linearized at the states it reaches at ``times_s`` [s] along the move (frozen time):
    per time, the largest real part [1/s], the elastic modes and |xdot| there (in typical sizes per s)."""
    spec = study.controller(name)
    bound = closed_loop_system(study, spec)
    out = []
    for lin in L.linearize_along(study, spec, times_s):
        rows = L.pole_table(lin, bound.system.typical_sizes, bound.system.state_names, study.plant.platform_radius_m)
        out.append(
            {
                "t_s": lin.t_s,
                "max_real_pole_1_s": L.max_real_pole(lin),
                "elastic_modes": [r.__dict__ for r in rows if r.group == "elastic"],
                "drift": float(np.abs(lin.drift / bound.system.typical_sizes).max()),
            }
        )
    return out


def analyze_variant(study: Study, name: str, points: int = DEFAULT_POINTS, times_s: list[float] | None = None) -> dict:
    """The analysis of one variant (see the module docstring) as JSON-ready data; ``times_s``: also
    along the move at these times [s] (:func:`along_trajectory`)."""
    spec = study.controller(name)
    radius_m = study.plant.platform_radius_m
    bound = L.loop_at_rest(study, spec, L.pose_of(study, "home"))
    home = L.linearize_at_rest(study, spec, "home", bound)
    final = L.linearize_at_rest(study, spec, "final", bound)
    poles = _poles(home, bound, radius_m)
    scale0 = study.plant.stiffness_scale
    scales = list(scale0 * np.logspace(0.0, -math.log10(STIFFNESS_SPAN), points))
    stiffness = L.stiffness_locus(study, spec, scales)
    stiffness_final = L.stiffness_locus(study, spec, scales, "final")
    out = {
        "kind": spec.kind,
        "label": spec.label,
        "reproduction": spec.reproduction,
        "states": home.state_space.nstates,
        "inert_states_left_out": bound.system.n_states - home.state_space.nstates,
        "poles": poles,
        "elastic_modes": [p for p in poles if p["group"] == "elastic"],
        "max_real_pole_home_1_s": L.max_real_pole(home),
        "max_real_pole_final_1_s": L.max_real_pole(final),
        "frequency_response": {
            "frequencies_hz": FREQUENCIES_HZ.tolist(),
            "elastic_m_per_nm": L.frequency_response(home, FREQUENCIES_HZ, "plant.elastic").tolist(),
            "tracking_m_per_nm": L.frequency_response(home, FREQUENCIES_HZ, "tracking.error").tolist(),
        },
        "stiffness_locus": _locus_data(stiffness, lambda s: L.epsilon_of(study, s)),
        "stiffness_locus_final": _locus_data(stiffness_final, lambda s: L.epsilon_of(study, s)),
        "composite_test": composite_test(study, stiffness, bound),
        "eps1_locus": None,
        "along_trajectory": along_trajectory(study, name, times_s) if times_s else [],
    }
    if ControllerStructure.of(spec).parts.fast_control and spec.observer:
        values = list(spec.gains.eps1 * np.logspace(0.0, math.log10(EPS1_SPAN), points))
        out["eps1_locus"] = _locus_data(L.eps1_locus(study, spec, values), lambda v: None)
    return out


def analyze_study(
    study: Study,
    variants: list[str] | None = None,
    points: int = DEFAULT_POINTS,
    progress: Callable | None = None,
    times_s: list[float] | None = None,
) -> dict:
    """The linear analysis of ``variants`` (default: all) of ``study``; ``progress(name)`` before each;
    ``times_s``: also linearized along the move at these times [s] (at most :data:`MAX_TIMES`)."""
    if not MIN_POINTS <= points <= MAX_POINTS:
        raise L.LinearAnalysisError(f"--points {points}: a locus has {MIN_POINTS} to {MAX_POINTS} values")
    times_s = list(times_s or [])
    if len(times_s) > MAX_TIMES:
        raise L.LinearAnalysisError(f"{len(times_s)} times along the move: at most {MAX_TIMES}")
    t_stop = study.simulation.t_stop_s
    for t in times_s:
        if not 0.0 <= t <= t_stop:
            raise L.LinearAnalysisError(
                f"--at {t:g}: a time along the run lies in [0, simulation.t_stop_s = {t_stop:g}] s"
            )
    names = variants or [c.name for c in study.controllers]
    start_cpu, start = time.process_time(), time.perf_counter()
    board = study.implementation
    continuous = study.model_copy(update={"implementation": None}) if board is not None else study
    data, without_continuous_form = {}, []
    for name in names:
        if board is not None and has_no_continuous_form(study, name):
            without_continuous_form.append(name)
            continue
        if progress:
            progress(name)
        data[name] = analyze_variant(continuous, name, points, times_s)
    sampled = sampled_analysis(study, names, progress) if board is not None else None
    home = L.pose_of(study, "home")
    return {
        "study": study.name,
        "home_pose": {"x_m": float(home[0]), "y_m": float(home[1]), "phi_rad": float(home[2])},
        "final_pose": dict(zip(("x_m", "y_m", "phi_rad"), map(float, L.final_pose(study)))),
        "epsilon_nominal": L.epsilon_of(study, study.plant.stiffness_scale),
        "stiffness_scale_nominal": study.plant.stiffness_scale,
        "points": points,
        "variants": data,
        "without_continuous_form": without_continuous_form,
        "sampled": sampled,
        "cpu_s": time.process_time() - start_cpu,
        "wall_s": time.perf_counter() - start,
    }


# --- the sampled-data loop -------------------------------------------------------------------------


def has_no_continuous_form(study: Study, name: str) -> bool:
    """A variant whose observer exists on a board only (the Kalman filter: its gain is designed per
    sample from the gauges' noise)."""
    spec = study.controller(name)
    structure = ControllerStructure.of(spec)
    return structure.parts.fast_control and spec.observer and study.discretization(spec) == "kalman"


def _scan_data(scan: S.RateScan) -> dict:
    return {
        "lowest_stable_hz": scan.lowest_stable_hz,
        "stable_intervals_hz": [list(i) for i in scan.stable_intervals],
        "crossings_hz": scan.crossings_hz,
        "rates_hz": scan.rates_hz,
        "spectral_radius": scan.radius,
        "evaluations": scan.evaluations,
    }


def _operating_point(loop: S.SampledLoop, rate_hz: float) -> dict:
    lin = loop.discretized(rate_hz)
    poles = [p.__dict__ for p in S.sampled_pole_table(loop, lin)]
    return {
        "spectral_radius": lin.spectral_radius,
        "stable": lin.spectral_radius < 1.0,
        "growth_rate_1_s": math.log(lin.spectral_radius) * rate_hz if lin.spectral_radius > 0 else -math.inf,
        "states": lin.phi.shape[0],
        "cells": list(lin.names),
        "poles": poles,
        "elastic_modes": [p for p in poles if p["group"] == "elastic"],
        "eigenvalues": [[float(z.real), float(z.imag)] for z in lin.eigenvalues],
    }


def sampled_variant(study: Study, name: str) -> dict:
    """The sampled loop of one variant (see the module docstring) as JSON-ready data."""
    spec = study.controller(name)
    board = study.implementation
    assert board is not None
    rate = board.sample_rate_hz
    home = S.SampledLoop.at_rest(study, spec, "home")
    final = S.SampledLoop.at_rest(study, spec, "final")
    structure = ControllerStructure.of(spec)
    own = study.discretization(spec) if structure.parts.fast_control and spec.observer else "–"
    scans = {}
    for method in S.discretizations_of(spec, study):
        if method == "–":
            scans[method] = _scan_data(S.lowest_stable_rate(home))
        else:
            s, c = S.with_discretization(study, spec, method)
            scans[method] = _scan_data(S.lowest_stable_rate(home, c, s))
    return {
        "kind": spec.kind,
        "label": spec.label,
        "discretization": own,
        "home": _operating_point(home, rate),
        "final": _operating_point(final, rate),
        "lowest_stable_rate": scans,
        "lowest_stable_rate_final": _scan_data(S.lowest_stable_rate(final)),
    }


def sampled_analysis(study: Study, names: list[str], progress: Callable | None = None) -> dict:
    """The sampled-data loop of ``names`` on the study's board (:mod:`.sampled`)."""
    board = study.implementation
    assert board is not None
    data = {}
    for name in names:
        if progress:
            progress(f"{name} on the board")
        data[name] = sampled_variant(study, name)
    low, high = S.RATE_RANGE_HZ
    return {
        "sample_rate_hz": board.sample_rate_hz,
        "delay_samples": board.delay_samples,
        "left_out": "the encoder's and the ADC's quantization, the gauge noise and bias (set to zero); "
        "the torque limit does not act at rest",
        "rate_range_hz": [low, high],
        "rates_per_decade": S.RATES_PER_DECADE,
        "variants": data,
    }
