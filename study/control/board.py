"""The controller on a controller board, as a system with memory (docs/board.md).

At each sample instant k T the board's ``update`` reads its inputs (the plant's signals), and in
this order:

1. samples the sensors: the encoder angle (quantized), the joint rate (ideal, backward difference
   or filtered difference), the gauges (the signal reaching the ADC, plus bias and white noise,
   quantized and clipped);
2. evaluates the control law (the controller's own SX function, :mod:`.controller`) on those samples
   with the observer estimate X^_k = z_k + D X_f1,k; on the first instant the estimate starts by the
   controller's initial rule from the first reading (:func:`~.controller.initial_observer_state`);
3. limits the torque, and applies it now (``delay_samples`` 0) or at the next instant (1);
4. advances the observer: z_k+1 = Phi z_k + Gamma X_f1,k (:func:`~.observer.discretized_observer`);
5. evaluates the law once more on the true signals, for the ground truth X_f1, X_f2 of the results.

Its outputs are held between the instants: the torque command it drives the motors with
(``command``), the samples, and the law's outputs as computed at the last instant (the ports of
:data:`~.controller.CONTROLLER_OUTPUTS`, but the law's torque before the limit is ``tau_law``).  Two
follow the time: ``reference``, the desired pose X_d(t), and ``tau``, the drives' torque that the
plant takes (its input ``tau``): the held command through the current loop's first-order lag, solved
exactly between the instants (so the lag adds no state and no solver steps; ``tau`` = ``command``
with ideal drives).  The names connect by name: every output that feeds the plant carries the
plant's input name, and no other output shares a name with an input it must not feed.  The numbers of the board (period,
resolutions, noise, limits, the observer's discretization) are parameters, so sweeping any of them
reuses one compiled loop.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from pm3rrr.study.definitions.implementation import VELOCITY_ESTIMATES, ImplementationSpec
from pm3rrr.study.definitions.study import ControllerSpec, Study
from pm3rrr.study.model.trajectory import reference_expressions
from pm3rrr.study.systems.discrete import HeldLag, memory_cells
from pm3rrr.study.systems.signals import Port, Signal, pose_port, vector_port
from pm3rrr.study.systems.system import BoundSystem, InitialRule, System, flat_functions, make_system_functions

from .controller import CONTROLLER_OUTPUTS, N_OBSERVER, OBSERVER_STATES, controller_system, initial_observer_state
from .observer import discretized_observer, kalman_observer, observer_matrices
from .parameters import named, trajectory_of
from .sensors import (
    GAUGES,
    STREAMS_PER_GAUGE,
    adc_reading,
    gaussian,
    minstd_next,
    noise_streams,
    quantize,
    velocity_filter_pole,
)
from .variants import ControllerStructure

LEGS = 3
BOARD_INPUTS = (
    vector_port("theta", "rad", "motor angle of leg {i} (at the encoder)"),
    vector_port("theta_dot", "rad/s", "true motor rate of leg {i} (read by velocity estimate ideal)"),
    vector_port("m", "1/m", "strain-gauge signal of link {i} as it reaches the ADC (after the anti-alias filter)"),
    vector_port("m_true", "1/m", "true root curvature of link {i} (the ground truth of X_f1)"),
    vector_port("m_dot", "1/(m.s)", "true curvature rate of link {i} (observer-off ablation; ground truth of X_f2)"),
    pose_port("eta_guess", "Newton start of the rigid forward kinematics"),
)
SAMPLE_PORTS = (
    vector_port("theta_measured", "rad", "encoder angle of leg {i} sampled at the last instant"),
    vector_port("theta_dot_measured", "rad/s", "joint rate estimate of leg {i} at the last instant"),
    vector_port("m_measured", "1/m", "gauge reading of link {i} at the last instant (ADC)"),
)
COMMAND_PORT = vector_port("command", "N.m", "torque command of motor {i} held by the board (limited, delayed)")
#: the torque the plant takes (the plant's input ``tau``): named so a by-name connection is right
TORQUE_PORT = vector_port(
    "tau", "N.m", "joint torque of motor {i} out of its drive (the held command through the current loop)"
)
#: the law's torque before the limit and the delay (the controller's ``tau``): renamed on the board,
#: where ``tau`` is the drives' torque
LAW_TORQUE = "tau_law"
LAW_PORTS = tuple(
    Port(LAW_TORQUE, tuple(s.renamed(s.name.replace("tau", LAW_TORQUE, 1)) for s in p.signals))
    if p.name == "tau"
    else p
    for p in CONTROLLER_OUTPUTS
)
#: the controller's output port each law port of the board is (by the board's name)
LAW_SOURCE = {board.name: law.name for board, law in zip(LAW_PORTS, CONTROLLER_OUTPUTS)}
BOARD_OUTPUTS = (COMMAND_PORT, TORQUE_PORT, *SAMPLE_PORTS, *LAW_PORTS)
#: the law's outputs the board holds (every controller output but the reference, which follows t)
HELD_LAW_PORTS = tuple(p for p in LAW_PORTS if p.name != "reference")

#: the board's numbers (after the controller's parameters), in the order of its parameter vector
BOARD_PARAMETERS = (
    Signal("board_sample_period_s", "s", "sample period T", minimum=0.0),
    Signal("board_delay_samples", "1", "1: the torque computed at k is applied at k + 1", minimum=0, maximum=1),
    Signal("board_encoder_step_rad", "rad", "joint-angle resolution of the encoder (0: exact)", minimum=0.0),
    Signal(
        "board_velocity_estimate", "1", "0 ideal, 1 backward difference, 2 filtered difference", minimum=0, maximum=2
    ),
    Signal("board_velocity_filter_pole", "1", "a = e^(-2 pi f_c T) of the velocity filter", minimum=0, maximum=1),
    Signal("board_gauge_noise_rms_per_m", "1/m", "RMS of the gauge noise per sample", minimum=0.0),
    Signal("board_gauge_bias_per_m", "1/m", "bias of the gauge reading"),
    Signal("board_adc_step_per_m", "1/m", "ADC step 2 full_scale / 2^bits (0: no ADC)", minimum=0.0),
    Signal("board_adc_full_scale_per_m", "1/m", "ADC range +-full_scale", minimum=0.0),
    Signal("board_torque_limited", "1", "1: the torque command is limited", minimum=0, maximum=1),
    Signal("board_torque_limit_nm", "N.m", "torque limit per joint", minimum=0.0),
    Signal(
        "board_current_loop_rate_per_s", "1/s", "2 pi x the current loop's bandwidth (0: ideal drives)", minimum=0.0
    ),
    *(
        Signal(f"board_observer_{name}", "1", f"observer discretization: entry {name} of Phi, Gamma or D (per leg)")
        for name in ("phi11", "phi12", "phi21", "phi22", "gamma1", "gamma2", "feed1", "feed2")
    ),
    *(
        Signal(
            f"board_noise_start[{k}]", "1", "start of a MINSTD noise stream (from noise_seed)", 1.0, 1.0, 2147483646.0
        )
        for k in range(1, STREAMS_PER_GAUGE * GAUGES + 1)
    ),
)


def _memory_signals() -> tuple[Signal, ...]:
    z = tuple(s.renamed(f"board_z_{s.name.removeprefix('observer_')}") for s in OBSERVER_STATES)
    cells = [
        *z,
        *vector_port("pending", "N.m", "torque computed at the last instant, applied at the next (delay 1)").signals,
        *vector_port("theta_previous", "rad", "encoder angle of leg {i} at the last instant").signals,
        *vector_port("velocity_filter", "rad/s", "velocity filter state of leg {i}").signals,
        *(Signal(f"noise_stream[{k}]", "1", "MINSTD state") for k in range(1, STREAMS_PER_GAUGE * GAUGES + 1)),
        Signal("started", "1", "0 until the first instant has run"),
        *vector_port("drive_torque", "N.m", "torque of drive {i} at the last instant").signals,
        Signal("instant_s", "s", "time of the last instant"),
    ]
    for port in (COMMAND_PORT, *SAMPLE_PORTS, *HELD_LAW_PORTS):
        cells += [s.renamed(f"held.{s.name}") for s in port.signals]
    return tuple(cells)


BOARD_MEMORY = _memory_signals()
#: the drives' torque between the instants: the held command through the current loop's lag, from
#: the torque reached at the last instant (the board's ``tau`` output; :mod:`~..systems.discrete`
#: reads it to discretize the loop exactly)
DRIVE_LAG = HeldLag(
    output=TORQUE_PORT.name,
    start="drive_torque",
    target="held.command",
    rate="board_current_loop_rate_per_s",
    since="instant_s",
)


def board_parameter_values(study: Study, spec: ControllerSpec, board: ImplementationSpec) -> np.ndarray:
    """The board's numbers for controller ``spec`` (order :data:`BOARD_PARAMETERS`)."""
    period = board.sample_period_s
    enc, vel, gauge, act = board.encoder, board.velocity, board.gauges, board.actuators
    encoder_step = (
        0.0 if enc.counts_per_rev is None else 2 * math.pi / (enc.counts_per_rev * study.plant.reduction_ratio)
    )
    pole = velocity_filter_pole(vel.cutoff_hz, period) if vel.cutoff_hz is not None else 0.0
    adc_step = gauge.adc_step_per_m
    phi, gamma, feed = observer_discretization(study, spec, period)
    return np.array(
        [
            period,
            float(board.delay_samples),
            encoder_step,
            float(VELOCITY_ESTIMATES.index(vel.estimate)),
            pole,
            gauge.noise_rms_per_m,
            gauge.bias_per_m,
            adc_step,
            float(gauge.full_scale_per_m or 0.0),
            float(act.torque_limit_nm is not None),
            float(act.torque_limit_nm or 0.0),
            2 * math.pi * float(act.current_loop_hz or 0.0),
            *phi.ravel(),
            *gamma,
            *feed,
            *noise_streams(board.noise_seed),
        ]
    )


def observer_discretization(study: Study, spec: ControllerSpec, period_s: float):
    """(Phi, Gamma, D) of ``spec``'s observer on the study's board (the identity and zeros for a
    structure without an observer: its estimate does not move).

    Discretization ``kalman``: the steady-state Kalman filter of the observer's model
    (:func:`~.observer.kalman_observer`) for the board's gauge noise after the ADC, mapped into X_f1's
    unit (X_f1 = m / eps^2 - ..., so its variance is that of m over eps^4), and the variant's
    process noise; else the high-gain observer (eq. 39) discretized."""
    structure = ControllerStructure.of(spec)
    if not (structure.parts.fast_control and structure.observer):
        return np.eye(2), np.zeros(2), np.zeros(2)
    k_s = spec.controller_plant(study.plant).derived().link_stiffness_nm3
    eps = float(np.sqrt(spec.epsilon_sq_scale / k_s))
    method = study.discretization(spec)
    if method == "kalman":
        assert study.implementation is not None
        variance = study.implementation.measurement_variance_per_m2() / eps**4
        return kalman_observer(eps, period_s, spec.process_noise, variance)
    g = spec.gains
    a, b = observer_matrices(eps, g.eps1, g.h_p, g.h_v)
    return discretized_observer(a, b, period_s, method)


def board_system(study: Study, spec: ControllerSpec) -> BoundSystem:
    """Controller ``spec`` on the study's board (``study.implementation``) as a system with memory."""
    board = study.implementation
    assert board is not None, "a board system needs the study's implementation: section"
    inner = controller_system(study, spec)
    structure = ControllerStructure.of(spec)
    n_ctrl = inner.system.n_parameters
    system = System(
        f"board_{structure.name}",
        (),
        BOARD_INPUTS,
        BOARD_OUTPUTS,
        (*inner.system.parameters, *BOARD_PARAMETERS),
        {"controller": {"name": inner.system.name, "key": inner.system.key}, "board": 1},
        lambda: {},
        feedthrough=False,
        memory=BOARD_MEMORY,
    )
    system.build = lambda: _board_functions(system, inner.system, structure.kind, n_ctrl)
    n_streams = STREAMS_PER_GAUGE * GAUGES

    def start(t, p, evaluate):  # nothing sampled yet: the first instant starts the observer
        d0 = type(p).zeros(len(BOARD_MEMORY))
        first = _memory_offsets()["noise_stream"]
        d0[first : first + n_streams] = p[n_ctrl + len(BOARD_PARAMETERS) - n_streams :]
        return type(p).zeros(0), d0

    system.initial = InitialRule(start, reads_outputs=False)
    return BoundSystem(system, np.concatenate([inner.values, board_parameter_values(study, spec, board)]))


def _memory_offsets() -> dict[str, int]:
    """Where each group of memory cells starts (by the cells' leading names)."""
    names = [s.name for s in BOARD_MEMORY]
    groups = {
        "z": "board_z_xf1[1]",
        "pending": "pending[1]",
        "theta_previous": "theta_previous[1]",
        "velocity_filter": "velocity_filter[1]",
        "noise_stream": "noise_stream[1]",
        "started": "started",
        "held": "held.command[1]",
    }
    return {group: names.index(first) for group, first in groups.items()}


def _board_functions(system: System, controller: System, kind: str, n_ctrl: int) -> dict[str, ca.Function]:
    law = flat_functions(controller)["dynamics"]  # (t, xhat, u, p, d) -> (xhat_dot, y): the SX law
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 0)
    u, p, d = ca.SX.sym("u", system.n_inputs), ca.SX.sym("p", system.n_parameters), ca.SX.sym("d", system.n_memory)
    inputs = {port.name: u[system.input_slice(port.name)] for port in system.inputs}
    p_ctrl, b = (
        p[:n_ctrl],
        dict(zip([s.name.removeprefix("board_") for s in BOARD_PARAMETERS], ca.vertsplit(p[n_ctrl:]))),
    )
    at = _memory_offsets()
    z = d[at["z"] : at["z"] + N_OBSERVER]
    pending = d[at["pending"] : at["pending"] + LEGS]
    theta_prev = d[at["theta_previous"] : at["theta_previous"] + LEGS]
    velocity_prev = d[at["velocity_filter"] : at["velocity_filter"] + LEGS]
    n_streams = STREAMS_PER_GAUGE * GAUGES
    streams = d[at["noise_stream"] : at["noise_stream"] + n_streams]
    started = d[at["started"]]
    held = d[at["held"] :]

    def cells(prefix: str):
        return ca.vertcat(*[d[k] for k in memory_cells(system, prefix)])

    drive_torque, held_command, instant = cells(DRIVE_LAG.start), cells(DRIVE_LAG.target), cells(DRIVE_LAG.since)

    def drive(time):
        """The drives' torque at ``time`` since the last instant: the held command through the current
        loop's first-order lag, solved exactly (y = c + (y_k - c) e^(-a (t - t_k))); a = 0: ideal."""
        rate = b[DRIVE_LAG.rate.removeprefix("board_")]
        lagged = held_command + (drive_torque - held_command) * ca.exp(-rate * (time - instant))
        return ca.if_else(rate > 0, lagged, held_command)

    # 1. the samples
    period = b["sample_period_s"]
    theta_m = quantize(inputs["theta"], b["encoder_step_rad"])
    previous = ca.if_else(started > 0, theta_prev, theta_m)
    difference = (theta_m - previous) / period
    pole = b["velocity_filter_pole"]
    filtered = ca.if_else(started > 0, pole * velocity_prev + (1 - pole) * difference, difference)
    estimate = b["velocity_estimate"]
    theta_dot_m = ca.if_else(estimate < 0.5, inputs["theta_dot"], ca.if_else(estimate < 1.5, difference, filtered))
    streams_next = minstd_next(streams)
    noise = gaussian(streams_next[:GAUGES], streams_next[GAUGES:])
    raw = inputs["m"] + b["gauge_bias_per_m"] + b["gauge_noise_rms_per_m"] * noise
    m_m = adc_reading(raw, b["adc_step_per_m"], b["adc_full_scale_per_m"])

    # 2. the law on the samples, the estimate from the observer (or, at the first instant, the rule)
    def law_inputs(theta, theta_dot, m):
        values = {
            "theta": theta,
            "theta_dot": theta_dot,
            "m": m,
            "m_dot": inputs["m_dot"],
            "eta_guess": inputs["eta_guess"],
        }
        return ca.vertcat(*[values[port.name] for port in controller.inputs])

    def law_outputs(xhat, theta, theta_dot, m) -> dict:
        _, y = law(t, xhat, law_inputs(theta, theta_dot, m), p_ctrl, ca.SX(0, 1))
        return {port.name: y[controller.output_slice(port.name)] for port in controller.outputs}

    measured_xf1 = law_outputs(ca.SX.zeros(N_OBSERVER), theta_m, theta_dot_m, m_m)["xf1_measured"]
    phi = [b[f"observer_{k}"] for k in ("phi11", "phi12", "phi21", "phi22")]
    gamma, feed = (b["observer_gamma1"], b["observer_gamma2"]), (b["observer_feed1"], b["observer_feed2"])
    z1, z2 = z[:LEGS], z[LEGS:]
    from_observer = ca.vertcat(z1 + feed[0] * measured_xf1, z2 + feed[1] * measured_xf1)
    xhat = ca.if_else(started > 0, from_observer, initial_observer_state(kind, measured_xf1))
    out = law_outputs(xhat, theta_m, theta_dot_m, m_m)

    # 3. the limit and the delay
    limit = b["torque_limit_nm"]
    limited = ca.if_else(b["torque_limited"] > 0.5, ca.fmin(ca.fmax(out["tau"], -limit), limit), out["tau"])
    command = ca.if_else(b["delay_samples"] > 0.5, ca.if_else(started > 0, pending, ca.SX.zeros(LEGS)), limited)

    # 4. the observer to the next instant (z_k = xhat_k - D y_k)
    x1, x2 = xhat[:LEGS] - feed[0] * measured_xf1, xhat[LEGS:] - feed[1] * measured_xf1
    z_next = ca.vertcat(
        phi[0] * x1 + phi[1] * x2 + gamma[0] * measured_xf1, phi[2] * x1 + phi[3] * x2 + gamma[1] * measured_xf1
    )

    # 5. the ground truth of the fast variables at this instant
    truth = law_outputs(xhat, inputs["theta"], inputs["theta_dot"], inputs["m_true"])
    out = {**out, "xf2_true": truth["xf2_true"]}
    held_next = ca.vertcat(command, theta_m, theta_dot_m, m_m, *[out[LAW_SOURCE[port.name]] for port in HELD_LAW_PORTS])
    torque_now = ca.if_else(started > 0, drive(t), ca.SX.zeros(LEGS))  # at rest before the first instant
    d_next = ca.vertcat(z_next, limited, theta_m, filtered, streams_next, ca.SX(1.0), torque_now, t, held_next)

    # outputs: the held cells, and the desired pose at t
    start, disp, duration = trajectory_of(named(p_ctrl), ca.vertcat)
    reference = reference_expressions(t, start, disp, duration)[0]
    k, pieces = 0, []
    for port in BOARD_OUTPUTS:
        if port.name == "reference":
            pieces.append(reference)
        elif port is TORQUE_PORT:
            pieces.append(drive(t))
        else:
            pieces.append(held[k : k + port.size])
            k += port.size
    fns = make_system_functions(
        system.name, (t, x, u, p, d), ca.SX(0, 1), ca.vertcat(*pieces), d_next, feedthrough=False
    )
    return fns
