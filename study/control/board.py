"""The controller on a controller board, as a system with memory (docs/board.md).

At each sample instant k T the board's ``update`` reads its inputs (the plant's signals), and in
this order:

1. samples the sensors: the encoders give counts and the ADCs codes (the signal reaching the ADC,
   plus bias and white noise, rounded and clipped: :func:`~.sensors.encoder_count`,
   :func:`~.sensors.adc_code`); from them the controller has the angle and the curvature
   (count x step) and the joint rate (ideal, backward difference or filtered difference);
2. evaluates the control law (the controller's own SX function, :mod:`.controller`) on those samples
   with the observer estimate X^_k = z_k + D X_f1,k; on the first instant the estimate starts by the
   controller's initial rule from the first reading (:func:`~.controller.initial_observer_state`);
3. limits the torque, and applies it now (``delay_samples`` 0) or at the next instant (1);
4. advances the observer: z_k+1 = Phi z_k + Gamma X_f1,k (:func:`~.observer.discretized_observer`);
5. evaluates the law once more on the true signals, for the ground truth X_f1, X_f2 of the results.

Steps 2-4 and the conversions of step 1 are one function, :func:`controller_step`: the controller
on the readings, what a board's firmware runs (the generated firmware, ``pm3rrr codegen``, is this
function in C, and the software-in-the-loop check calls that C here in its place).  The rest (the
sensors, the drives, the ground truth, the held outputs) is the simulated board around it.

Its outputs are held between the instants: the torque command it drives the motors with
(``command``), the samples, and the law's outputs as computed at the last instant (the ports of
:data:`~.controller.CONTROLLER_OUTPUTS`, but the law's torque before the limit is ``tau_law``).  Two
follow the time: ``reference``, the desired pose X_d(t), and ``tau``, the drives' torque that the
plant takes (its input ``tau``): the held command through the current loop's first-order lag, solved
exactly between the instants (so the lag adds no state and no solver steps; ``tau`` = ``command``
with ideal drives).  The names connect by name: every output that feeds the plant carries the
plant's input name, and no other output shares a name with an input it must not feed.  The numbers
of the board (period, resolutions, noise, limits, the observer's discretization) are parameters, so
sweeping any of them reuses one compiled loop.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from pm3rrr.study.definitions.implementation import VELOCITY_ESTIMATES, ImplementationSpec
from pm3rrr.study.definitions.study import ControllerSpec, Study
from pm3rrr.study.model.trajectory import reference_expressions
from pm3rrr.study.systems.derived import flat_functions
from pm3rrr.study.systems.discrete import HeldLag, memory_cells
from pm3rrr.study.systems.signals import Port, Signal, pose_port, vector_port
from pm3rrr.study.systems.system import BoundSystem, InitialRule, System, make_system_functions

from .controller import CONTROLLER_OUTPUTS, N_OBSERVER, OBSERVER_STATES, controller_system, initial_observer_state
from .observer import discretized_observer, kalman_observer, observer_matrices
from .parameters import named, trajectory_of
from .sensors import (
    GAUGES,
    STREAMS_PER_GAUGE,
    adc_code,
    encoder_count,
    gaussian,
    minstd_next,
    noise_streams,
    reading_value,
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


def _group(name: str) -> str:
    """A memory cell's group: its name up to the index or the pose axis (``board_z_xf1[2]`` ->
    ``board_z``, ``held.eta_x`` -> ``held.eta``)."""
    if name.startswith("board_z_"):
        return "board_z"
    if name.startswith("held.eta_"):
        return "held.eta"
    return name.split("[")[0]


#: the cells of :data:`BOARD_MEMORY` the controller on the samples keeps from one instant to the next
#: (the observer, the delayed torque, the velocity estimate's past, whether it has started, and the
#: last rigid pose, the firmware's Newton start): the generated firmware's memory
#: (:func:`controller_step`); the other cells are the simulation's (noise streams, drives, held outputs)
CONTROLLER_MEMORY = tuple(
    s
    for s in BOARD_MEMORY
    if _group(s.name) in ("board_z", "pending", "theta_previous", "velocity_filter", "started", "held.eta")
)
#: the readings a board's converters give at an instant (:func:`~.sensors.encoder_count`,
#: :func:`~.sensors.adc_code`): what the controller on the samples and the firmware read
READING_PORTS = (
    vector_port("encoder_counts", "1", "encoder count of motor {i}: the joint angle in encoder steps"),
    vector_port("adc_codes", "1", "ADC code of gauge {i}: the gauge reading in ADC steps"),
)
#: the controller on the samples' outputs besides its next memory (:func:`controller_step`)
STEP_OUTPUTS = (COMMAND_PORT, *SAMPLE_PORTS, *HELD_LAW_PORTS)


def board_system(study: Study, spec: ControllerSpec, step: ca.Function | None = None) -> BoundSystem:
    """Controller ``spec`` on the study's board (``study.implementation``) as a system with memory.

    ``step``: a function with the signature of :func:`controller_step` to call at each instant in
    place of the controller on the samples (the software-in-the-loop check calls the generated
    firmware there); default: the controller's own law, inlined."""
    board = study.implementation
    assert board is not None, "a board system needs the study's implementation: section"
    inner = controller_system(study, spec)
    structure = ControllerStructure.of(spec)
    n_ctrl = inner.system.n_parameters
    key = {"controller": {"name": inner.system.name, "key": inner.system.key}, "board": 1}
    if step is not None:
        key["step"] = step.name()
    system = System(
        f"board_{structure.name}",
        (),
        BOARD_INPUTS,
        BOARD_OUTPUTS,
        (*inner.system.parameters, *BOARD_PARAMETERS),
        key,
        lambda: {},
        feedthrough=False,
        memory=BOARD_MEMORY,
    )
    system.build = lambda: _board_functions(system, inner.system, step or controller_step(inner.system, structure.kind))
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


def _cells(d, signals) -> ca.SX:
    """The entries of board memory ``d`` (order :data:`BOARD_MEMORY`) holding ``signals``."""
    index = {s.name: k for k, s in enumerate(BOARD_MEMORY)}
    return ca.vertcat(*[d[index[s.name]] for s in signals])


def _board_parameters(p, n_ctrl: int) -> dict:
    """The board's numbers by name (``board_`` dropped) from a board system's parameter vector."""
    return dict(zip([s.name.removeprefix("board_") for s in BOARD_PARAMETERS], ca.vertsplit(p[n_ctrl:])))


_STEPS: dict[tuple, ca.Function] = {}


def controller_step(controller: System, kind: str, single: bool = False) -> ca.Function:
    """What the board's controller computes at an instant from its readings (docs/board.md, steps 2-4
    and the conversions of step 1), as one SX function: the part of the board a firmware runs.

    ``(t, encoder_counts, adc_codes, theta_dot, m_dot, eta_guess, memory, p) -> (memory_next,
    command, theta_measured, theta_dot_measured, m_measured, <the law's held outputs>)``: ``t`` the
    instant [s]; the readings (:data:`READING_PORTS`); ``theta_dot`` [rad/s] the true rate (read by the
    velocity estimate ``ideal`` only), ``m_dot`` [1/(m s)] the true curvature rate (read by the
    observer-off ablation only), ``eta_guess`` the rigid FK's Newton start; ``memory`` the cells
    :data:`CONTROLLER_MEMORY`; ``p`` the board system's parameter vector.

    ``single``: the forms of the float32 firmware, the same in exact arithmetic but without the
    cancellations single precision cannot afford (docs/codegen.md): the encoder's backward
    difference is the difference of its counts times step / T, where the board takes it of the
    angles (whose rounding, 1.2e-7 of the angle, is a tenth of a 17-bit encoder's step; the last
    count is the last angle / step, rounded: exact while |count| < 2^22); and the observer advances
    about its rest point, z_k+1 = e y + Phi (z - e y) with e = (I - Phi)^-1 Gamma (the estimate at
    rest under a constant reading), where the board sums Phi z and Gamma y (at 10 kHz Phi21 z1 and
    Gamma2 y are 1.3e3 times the reading and cancel to its innovation).

    Built once per process for each controller structure (the numbers are parameters)."""
    key = (controller.name, controller.digest(), kind, single)
    if key not in _STEPS:
        _STEPS[key] = _controller_step(controller, kind, single)
    return _STEPS[key]


def _controller_step(controller: System, kind: str, single: bool) -> ca.Function:
    n_ctrl = controller.n_parameters
    law = flat_functions(controller)["dynamics"]  # (t, xhat, u, p, d) -> (xhat_dot, y): the SX law
    t = ca.SX.sym("t")
    counts, codes = ca.SX.sym("encoder_counts", LEGS), ca.SX.sym("adc_codes", GAUGES)
    true_rate, true_curvature_rate, eta_guess = (
        ca.SX.sym("theta_dot", LEGS),
        ca.SX.sym("m_dot", LEGS),
        ca.SX.sym("eta_guess", 3),
    )
    memory = ca.SX.sym("memory", len(CONTROLLER_MEMORY))
    p = ca.SX.sym("p", n_ctrl + len(BOARD_PARAMETERS))
    p_ctrl, b = p[:n_ctrl], _board_parameters(p, n_ctrl)
    cell = {s.name: memory[k] for k, s in enumerate(CONTROLLER_MEMORY)}
    z = ca.vertcat(*[cell[s.name] for s in CONTROLLER_MEMORY if s.name.startswith("board_z_")])
    pending = ca.vertcat(*[cell[f"pending[{i}]"] for i in (1, 2, 3)])
    theta_prev = ca.vertcat(*[cell[f"theta_previous[{i}]"] for i in (1, 2, 3)])
    velocity_prev = ca.vertcat(*[cell[f"velocity_filter[{i}]"] for i in (1, 2, 3)])
    started = cell["started"]

    # 1. the readings' values, the joint rate
    period = b["sample_period_s"]
    theta_m = reading_value(counts, b["encoder_step_rad"])
    previous = ca.if_else(started > 0, theta_prev, theta_m)
    if single:
        step = b["encoder_step_rad"]
        difference = (counts - ca.floor(previous / step + 0.5)) * (step / period)
    else:
        difference = (theta_m - previous) / period
    pole = b["velocity_filter_pole"]
    filtered = ca.if_else(started > 0, pole * velocity_prev + (1 - pole) * difference, difference)
    estimate = b["velocity_estimate"]
    theta_dot_m = ca.if_else(estimate < 0.5, true_rate, ca.if_else(estimate < 1.5, difference, filtered))
    m_m = reading_value(codes, b["adc_step_per_m"])

    # 2. the law on the samples, the estimate from the observer (or, at the first instant, the rule)
    def law_outputs(xhat) -> dict:
        values = {"theta": theta_m, "theta_dot": theta_dot_m, "m": m_m, "m_dot": true_curvature_rate}
        values["eta_guess"] = eta_guess
        _, y = law(t, xhat, ca.vertcat(*[values[port.name] for port in controller.inputs]), p_ctrl, ca.SX(0, 1))
        return {port.name: y[controller.output_slice(port.name)] for port in controller.outputs}

    measured_xf1 = law_outputs(ca.SX.zeros(N_OBSERVER))["xf1_measured"]
    phi = [b[f"observer_{k}"] for k in ("phi11", "phi12", "phi21", "phi22")]
    gamma, feed = (b["observer_gamma1"], b["observer_gamma2"]), (b["observer_feed1"], b["observer_feed2"])
    z1, z2 = z[:LEGS], z[LEGS:]
    from_observer = ca.vertcat(z1 + feed[0] * measured_xf1, z2 + feed[1] * measured_xf1)
    xhat = ca.if_else(started > 0, from_observer, initial_observer_state(kind, measured_xf1))
    out = law_outputs(xhat)

    # 3. the limit and the delay
    limit = b["torque_limit_nm"]
    limited = ca.if_else(b["torque_limited"] > 0.5, ca.fmin(ca.fmax(out["tau"], -limit), limit), out["tau"])
    command = ca.if_else(b["delay_samples"] > 0.5, ca.if_else(started > 0, pending, ca.SX.zeros(LEGS)), limited)

    # 4. the observer to the next instant (z_k = xhat_k - D y_k)
    x1, x2 = xhat[:LEGS] - feed[0] * measured_xf1, xhat[LEGS:] - feed[1] * measured_xf1
    z_next = ca.vertcat(
        phi[0] * x1 + phi[1] * x2 + gamma[0] * measured_xf1, phi[2] * x1 + phi[3] * x2 + gamma[1] * measured_xf1
    )
    if single:  # about the rest point e y, (I - Phi) e = Gamma (none without an observer: Phi = I)
        det = (1 - phi[0]) * (1 - phi[3]) - phi[1] * phi[2]
        safe = ca.if_else(det != 0, det, 1)
        e1 = ((1 - phi[3]) * gamma[0] + phi[1] * gamma[1]) / safe
        e2 = (phi[2] * gamma[0] + (1 - phi[0]) * gamma[1]) / safe
        d1, d2 = x1 - e1 * measured_xf1, x2 - e2 * measured_xf1
        rest = ca.vertcat(e1 * measured_xf1 + phi[0] * d1 + phi[1] * d2, e2 * measured_xf1 + phi[2] * d1 + phi[3] * d2)
        z_next = ca.if_else(det != 0, rest, z_next)
    following = {"pending": limited, "theta_previous": theta_m, "velocity_filter": filtered, "started": ca.SX(1.0)}
    following |= {"held.eta": out["eta"]}
    memory_next = _assemble(CONTROLLER_MEMORY, {"board_z": z_next, **following})
    outputs = {"command": command, "theta_measured": theta_m, "theta_dot_measured": theta_dot_m, "m_measured": m_m}
    outputs |= {port.name: out[LAW_SOURCE[port.name]] for port in HELD_LAW_PORTS}
    names = ["t", *(port.name for port in READING_PORTS), "theta_dot", "m_dot", "eta_guess", "memory", "p"]
    return ca.Function(
        f"board_step_{controller.name.removeprefix('controller_')}",
        [t, counts, codes, true_rate, true_curvature_rate, eta_guess, memory, p],
        [memory_next, *(outputs[port.name] for port in STEP_OUTPUTS)],
        names,
        ["memory_next", *(port.name for port in STEP_OUTPUTS)],
        {"cse": True},
    )


def _assemble(cells, groups: dict) -> ca.SX:
    """The vector of ``cells`` from each group's expression (in the cells' order, each group's
    entries in turn)."""
    taken = dict.fromkeys(groups, 0)
    pieces = []
    for cell in cells:
        group = _group(cell.name)
        pieces.append(groups[group][taken[group]])
        taken[group] += 1
    return ca.vertcat(*pieces)


def _board_functions(system: System, controller: System, step: ca.Function) -> dict[str, ca.Function]:
    n_ctrl = controller.n_parameters
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 0)
    u, p, d = ca.SX.sym("u", system.n_inputs), ca.SX.sym("p", system.n_parameters), ca.SX.sym("d", system.n_memory)
    inputs = {port.name: u[system.input_slice(port.name)] for port in system.inputs}
    b = _board_parameters(p, n_ctrl)
    at = _memory_offsets()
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

    # 1. the sensors: the encoders' counts, the gauges through bias and noise to the ADC's codes
    counts = encoder_count(inputs["theta"], b["encoder_step_rad"])
    streams_next = minstd_next(streams)
    noise = gaussian(streams_next[:GAUGES], streams_next[GAUGES:])
    raw = inputs["m"] + b["gauge_bias_per_m"] + b["gauge_noise_rms_per_m"] * noise
    codes = adc_code(raw, b["adc_step_per_m"], b["adc_full_scale_per_m"])

    # 2.-4. the controller on the readings
    result = step(
        t, counts, codes, inputs["theta_dot"], inputs["m_dot"], inputs["eta_guess"], _cells(d, CONTROLLER_MEMORY), p
    )
    memory_next, out = result[0], dict(zip([port.name for port in STEP_OUTPUTS], result[1:]))

    # 5. the ground truth of the fast variables at this instant: the law on the true signals (X_f2
    # does not depend on the estimate, so none is given)
    law = flat_functions(controller)["dynamics"]
    true_inputs = {**inputs, "m": inputs["m_true"]}
    _, y = law(
        t,
        ca.SX.zeros(N_OBSERVER),
        ca.vertcat(*[true_inputs[q.name] for q in controller.inputs]),
        p[:n_ctrl],
        ca.SX(0, 1),
    )
    out = {**out, "xf2_true": y[controller.output_slice("xf2_true")]}
    held_next = ca.vertcat(*[out[port.name] for port in (COMMAND_PORT, *SAMPLE_PORTS, *HELD_LAW_PORTS)])
    torque_now = ca.if_else(started > 0, drive(t), ca.SX.zeros(LEGS))  # at rest before the first instant
    following = dict(zip([c.name for c in CONTROLLER_MEMORY], ca.vertsplit(memory_next)))
    next_cells = []
    k_stream, k_torque, k_held = 0, 0, 0
    for cell in BOARD_MEMORY:
        if cell.name in following and not cell.name.startswith("held."):
            next_cells.append(following[cell.name])
        elif cell.name.startswith("noise_stream"):
            next_cells.append(streams_next[k_stream])
            k_stream += 1
        elif cell.name.startswith("drive_torque"):
            next_cells.append(torque_now[k_torque])
            k_torque += 1
        elif cell.name == "instant_s":
            next_cells.append(t)
        else:
            next_cells.append(held_next[k_held])
            k_held += 1
    d_next = ca.vertcat(*next_cells)

    # outputs: the held cells, and the desired pose at t
    start, disp, duration = trajectory_of(named(p[:n_ctrl]), ca.vertcat)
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
    return make_system_functions(
        system.name, (t, x, u, p, d), ca.SX(0, 1), ca.vertcat(*pieces), d_next, feedthrough=False
    )
