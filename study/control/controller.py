"""The composite control law of each controller structure, as a system (SPEC 4).

Inputs (the sensors of SPEC 2.5 and the Newton start): theta [rad], theta_dot [rad/s], m [1/m],
m_dot [1/(m s)] (the true curvature rate: the observer-off ablation's fast velocity, and the
ground truth of the ``xf2_true`` output) and eta_guess [m, m, rad] (the start of the rigid FK's
Newton iteration: the plant pose in the closed loop, the last eta in a controller FMU).  States:
the observer's X^f1, X^f2 (zero for kinds without fast control).  Outputs: the torque and its
parts, the rigid pose eta, the manifold curvature, the fast variables the law uses and the
measured ones, the desired pose X_d(t).

One function per *structure* (:mod:`.variants`): gains, eps^2 scale, trajectory and the
controller-model plant parameters are parameters (:mod:`.parameters`), so a structure is built
once and serves every run that differs only in numbers (the engine, sweeps and FMUs alike).  The
engine's function is an MX graph over the SX parts of :mod:`.parts`; the FMUs' is the same law
inlined into one SX function (its ``build_flat``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from pm3rrr.study.definitions.study import ControllerSpec, Study
from pm3rrr.study.model.parameters import DerivedPlant
from pm3rrr.study.systems.symbolic import solve
from pm3rrr.study.systems.system import (
    BoundSystem,
    InitialRule,
    Signal,
    System,
    make_system_functions,
    pose_port,
    vector_port,
)

from .observer import observer_derivative
from .parameters import GAIN_NAMES, controller_parameter_values, controller_parameters, model_vector, named
from .parts import part_functions, with_correction
from .sliding import sliding_torque
from .variants import ControllerStructure

#: the observer states with their units and typical sizes (atol scale, FMU nominal): X_f1 = m/eps^2 - ...
#: is in N m^2 (m [1/m] times k_s [N m^3]); X_f2 = eps dX_f1/dt in N^(1/2) m^(1/2) / s
OBSERVER_STATES = tuple(
    Signal(f"observer_xf{k}[{i}]", unit, f"observer state X^f{k} of leg {i}", typical)
    for k, unit, typical in ((1, "N.m2", 1.0), (2, "N^(1/2).m^(1/2)/s", 10.0))
    for i in (1, 2, 3)
)
N_OBSERVER = len(OBSERVER_STATES)
CONTROLLER_INPUTS = (
    vector_port("theta", "rad", "motor angle of leg {i} (encoder)"),
    vector_port("theta_dot", "rad/s", "motor rate of leg {i} (encoder)"),
    vector_port("m", "1/m", "root curvature of active link {i} (strain gauge)"),
    vector_port(
        "m_dot",
        "1/(m.s)",
        "true curvature rate of link {i} (the control law reads it only when the "
        "observer is off; otherwise it only gives xf2_true)",
    ),
    pose_port("eta_guess", "Newton start of the rigid forward kinematics"),
)
CONTROLLER_OUTPUTS = (
    vector_port("tau", "N.m", "joint torque command of leg {i}"),
    vector_port("tau0", "N.m", "backstepping (slow) torque of leg {i}"),
    vector_port("eps2_tau2", "N.m", "applied corrective torque eps^2 tau2 of leg {i}"),
    vector_port("tauf", "N.m", "sliding-mode fast torque of leg {i}"),
    pose_port("eta", "rigid pose FK_rigid(theta) seen by the controller"),
    vector_port("manifold_curvature", "1/m", "curvature on the manifold, leg {i}"),
    vector_port(
        "xf1_hat",
        "N.m2",
        "fast variable X_f1 the control law uses (the observer's estimate; the "
        "measured X_f1 when the observer is off), leg {i}",
    ),
    vector_port(
        "xf2_hat",
        "N^(1/2).m^(1/2)/s",
        "fast velocity X_f2 the control law uses (the observer's "
        "estimate; from the true rate when the observer is off), leg {i}",
    ),
    vector_port("xf1_measured", "N.m2", "X_f1 from the strain gauges, leg {i}"),
    vector_port("xf2_true", "N^(1/2).m^(1/2)/s", "z2 - eps h10' from the true curvature rate m_dot, leg {i}"),
    pose_port("reference", "desired pose X_d(t)"),
)


@dataclass
class _FastTerms:
    """The order-0 blocks the sliding torque needs, evaluated at the measured eta."""

    j12: object
    j22: object
    jac_theta_eta: object


def control_law(structure: ControllerStructure, t, x, inputs: dict, p, sym) -> dict:
    """The outputs (by port name) and ``xhat_dot`` of ``structure`` from CasADi ``t``, observer
    state ``x``, inputs by port name and the parameter vector ``p``; ``sym`` is ca.MX (a graph
    calling the SX parts) or ca.SX (those parts inlined)."""
    kind = structure.parts
    parts = part_functions(with_correction(structure))
    entries = named(p)
    gains = {g: entries[f"gain_{g}"] for g in GAIN_NAMES}
    k_s = DerivedPlant.from_vector(model_vector(entries)).link_stiffness_nm3
    eps_sq = entries["epsilon_sq_scale"] / k_s
    eps = eps_sq**0.5
    k_tilde = k_s * eps_sq
    theta, theta_dot, m, m_dot = inputs["theta"], inputs["theta_dot"], inputs["m"], inputs["m_dot"]

    # the converged Newton FK depends on theta alone (SPEC 2.5, implicit function theorem): its
    # start value carries no derivative, so the engine's Jacobian needs no sweep through the guess
    # (the SX form keeps the exact derivative of the unrolled iteration: SX cannot stop one)
    guess = ca.stop_diff(inputs["eta_guess"], 1) if sym is ca.MX else inputs["eta_guess"]
    eta, jac = parts["fk"](theta, guess, ca.vertcat(*model_vector(entries)))
    eta_dot = solve(jac, theta_dot)
    slow = parts["slow"](eta=eta, eta_dot=eta_dot, t=t, params=p)
    h_v, h_dot_v = slow["h10"], slow["h10_dot"]
    if kind.manifold_correction:
        corr = parts["correction"](
            eta=eta,
            eta_dot=eta_dot,
            h10=h_v,
            h10_dot=h_dot_v,
            h10_ddot=slow["h10_ddot"],
            jinv_dot=slow["jinv_dot"],
            params=p,
        )
        tau2_applied, manifold_z = eps_sq * corr["tau2"], h_v + eps_sq * corr["h12"]
    else:
        tau2_applied, manifold_z = sym.zeros(3), h_v

    z1, z2 = m / eps_sq, m_dot / eps
    xf1 = z1 - manifold_z
    xf2_model = z2 - eps * h_dot_v  # SPEC 4: the fast velocity to the order kept
    if not kind.fast_control:
        xhat_dot, tau_f = sym.zeros(N_OBSERVER), sym.zeros(3)
        xf1_used, xf2_used = xf1, xf2_model
    else:
        if structure.observer:
            d1, d2 = observer_derivative(xf1, x[0:3], x[3:6], eps, gains["eps1"], gains["h_p"], gains["h_v"])
            xhat_dot = ca.vertcat(d1, d2)
            xf1_used, xf2_used = x[0:3], x[3:6]
        else:
            xhat_dot = sym.zeros(N_OBSERVER)
            xf1_used, xf2_used = xf1, xf2_model
        fast_terms = _FastTerms(j12=slow["j12"], j22=slow["j22"], jac_theta_eta=slow["jac"])
        tau_f = sliding_torque(
            fast_terms,
            xf1_used,
            xf2_used,
            k_tilde,
            gains["k_f"],
            gains["delta1"],
            gains["delta2"],
            structure.switching,
            entries["stiffness_cancelling"],
        )
    return {
        "xhat_dot": xhat_dot,
        "tau": slow["tau0"] + tau2_applied + tau_f,
        "tau0": slow["tau0"],
        "eps2_tau2": tau2_applied,
        "tauf": tau_f,
        "eta": eta,
        "manifold_curvature": eps_sq * manifold_z,
        "xf1_hat": xf1_used,
        "xf2_hat": xf2_used,
        "xf1_measured": xf1,
        "xf2_true": xf2_model,
        "reference": slow["reference"],
    }


def _functions(structure: ControllerStructure, system: System, sym) -> dict[str, ca.Function]:
    t, x, u, p, d = (
        sym.sym("t"),
        sym.sym("x", N_OBSERVER),
        sym.sym("u", system.n_inputs),
        sym.sym("p", system.n_parameters),
        sym.sym("d", 0),
    )
    inputs = {port.name: u[system.input_slice(port.name)] for port in system.inputs}
    outs = control_law(structure, t, x, inputs, p, sym)
    y = ca.vertcat(*[outs[port.name] for port in system.outputs])
    return make_system_functions(f"controller_{structure.name}", (t, x, u, p, d), outs["xhat_dot"], y)


def initial_observer_state(kind: str, xf1_measured):
    """X^f1(t0) = X_f1(t0) from the measured curvature, X^f2(t0) = 0 (SPEC 4); zeros without fast
    control.  Works on numbers and CasADi expressions (the FMUs evaluate it in C)."""
    zeros = np.zeros if isinstance(xf1_measured, np.ndarray) else type(xf1_measured).zeros
    if not ControllerStructure(kind).parts.fast_control:
        return zeros(N_OBSERVER)
    if isinstance(xf1_measured, np.ndarray):
        return np.concatenate([xf1_measured, np.zeros(3)])
    return ca.vertcat(xf1_measured, zeros(3))


def controller_system(study: Study, spec: ControllerSpec) -> BoundSystem:
    """Controller variant ``spec`` as a system (states X^f1, X^f2) with the study's values."""
    structure = ControllerStructure.of(spec)
    system = System(
        f"controller_{structure.name}",  # by structure: variants that differ in numbers share it (im, im_nc)
        OBSERVER_STATES,
        CONTROLLER_INPUTS,
        CONTROLLER_OUTPUTS,
        controller_parameters(),
        {"structure": structure.__dict__},
        lambda: {},
    )
    measured = system.output_slice("xf1_measured")

    def start(t, p, evaluate):  # the observer from the gauges at the start, the one initial rule (SPEC 4)
        y = evaluate(type(p).zeros(N_OBSERVER), type(p).zeros(0))
        return initial_observer_state(structure.kind, y[measured]), type(p).zeros(0)

    system.initial = InitialRule(start, reads_outputs=True)
    system.build = lambda: _functions(structure, system, ca.MX)
    system.build_flat = lambda: _functions(structure, system, ca.SX)
    return BoundSystem(system, controller_parameter_values(study, spec))
