"""The controller on a board: a sampled-data loop with the torque held and the observer discretized.

At the sample instants k T the board reads the encoders and the gauges, evaluates the control law
with its observer estimate X^_k and holds the torque tau_k until the next instant (zero-order hold);
the observer is advanced to the next instant by the exact discretization of its linear equations
(eq. 39) for the gauge sample held over the period:

    X^_{k+1} = Phi X^_k + Gamma X_f1,k,    Phi = e^{A T},  Gamma = int_0^T e^{A s} ds B

per leg, with A, B of :func:`~.observer.observer_matrices`.  Between instants only the plant is
integrated (``memory``: the estimate for the next instant and the held torque), so the compiled
integrator takes about one step per sample; the high-gain observer's poles (about -4e4 1/s at the
paper's gains) are stable for any T in this form, where a forward-Euler observer needs T < 2/4e4.

The loop's outputs between instants are the continuous loop's at the held values: ``actuator.tau``
(the time series' torque) is the held torque; the law's parts (``controller.tau0`` ...) and the
estimates are evaluated at the current plant state with the estimate for the next instant.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.linalg import expm

from pm3rrr.study.spec.study import ControllerSpec, Study
from pm3rrr.study.systems.signals import Signal
from pm3rrr.study.systems.system import (
    ARGUMENTS,
    BoundSystem,
    InitialRule,
    System,
    flat_functions,
    initial_state,
    inputs_with,
)

from .controller import N_OBSERVER
from .observer import observer_matrices
from .variants import ControllerStructure

#: the input the board drives (fed from ``controller.tau``) and where the law's torque is read
HELD_INPUT, LAW_OUTPUT, OBSERVER_INPUT = "actuator.command", "controller.tau", "controller.xf1_measured"
LEGS = 3
DISCRETE_OBSERVER = tuple(
    Signal(f"observer_{name}", "1", f"discrete observer: entry {name} of Phi = e^(A T) or Gamma (per leg)")
    for name in ("phi11", "phi12", "phi21", "phi22", "gamma1", "gamma2")
)
HELD_TORQUE = tuple(
    Signal(f"held.tau[{i}]", "N.m", f"torque of motor {i} held since the last instant") for i in (1, 2, 3)
)


def zoh_observer(spec: ControllerSpec, study: Study, sample_period_s: float) -> np.ndarray:
    """(phi11, phi12, phi21, phi22, gamma1, gamma2) of the observer's exact discretization for a
    gauge sample held over ``sample_period_s`` [s]; the identity and zero for a structure without an
    observer (its estimate does not move)."""
    structure = ControllerStructure.of(spec)
    if not (structure.parts.fast_control and structure.observer):
        return np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    k_s = spec.controller_plant(study.plant).derived().link_stiffness_nm3
    eps = float(np.sqrt(spec.epsilon_sq_scale / k_s))
    g = spec.gains
    a, b = observer_matrices(eps, g.eps1, g.h_p, g.h_v)
    block = np.zeros((3, 3))
    block[:2, :2], block[:2, 2] = a, b
    e = expm(block * sample_period_s)  # [[Phi, Gamma], [0, 1]] (Van Loan)
    return np.array([e[0, 0], e[0, 1], e[1, 0], e[1, 1], e[0, 2], e[1, 2]])


def digital_loop_system(open_loop: BoundSystem, spec: ControllerSpec, study: Study, sample_period_s: float):
    """The sampled-data loop from the closed loop ``open_loop`` whose ``actuator.command`` is left
    unwired (its states: the plant's, then the observer's last); the discretization's six numbers
    are parameters after the loop's."""
    inner = open_loop.system
    n_plant = inner.n_states - N_OBSERVER
    kept = tuple(p for p in inner.inputs if p.name != HELD_INPUT)
    law, gauge = inner.output_slice(LAW_OUTPUT), inner.output_slice(OBSERVER_INPUT)
    memory = (*inner.states[n_plant:], *HELD_TORQUE)

    def build():
        flat = flat_functions(inner)["dynamics"]
        t, x, u = ca.SX.sym("t"), ca.SX.sym("x", n_plant), ca.SX.sym("u", sum(p.size for p in kept))
        p, d = ca.SX.sym("p", inner.n_parameters + len(DISCRETE_OBSERVER)), ca.SX.sym("d", len(memory))
        xhat, tau = d[:N_OBSERVER], d[N_OBSERVER:]
        u_inner = inputs_with(inner, HELD_INPUT, u, tau)
        xdot, y = flat(t, ca.vertcat(x, xhat), u_inner, p[: inner.n_parameters], ca.SX(0, 1))
        phi11, phi12, phi21, phi22, gamma1, gamma2 = ca.vertsplit(p[inner.n_parameters :])
        x1, x2, measured = xhat[:LEGS], xhat[LEGS:], y[gauge]
        xhat_next = ca.vertcat(phi11 * x1 + phi12 * x2 + gamma1 * measured, phi21 * x1 + phi22 * x2 + gamma2 * measured)
        opts = {"cse": True}
        args = [t, x, u, p, d]
        return {
            "dynamics": ca.Function(
                f"{name}_dynamics", args, [xdot[:n_plant], y], list(ARGUMENTS), ["xdot", "y"], opts
            ),
            "update": ca.Function(
                f"{name}_update", args, [ca.vertcat(xhat_next, y[law])], list(ARGUMENTS), ["d_next"], opts
            ),
        }

    name = f"{inner.name.removesuffix('_open')}_digital"
    system = System(
        name,
        inner.states[:n_plant],
        kept,
        inner.outputs,
        (*inner.parameters, *DISCRETE_OBSERVER),
        {"digital": {"name": inner.name, "key": inner.key}},
        build,
        feedthrough=inner.feedthrough,
        memory=memory,
    )
    system.build_flat = build

    def start(t, p, evaluate):  # the continuous loop's start: plant at rest, observer from the gauges
        def inner_outputs(x_full, d):
            return evaluate(x_full[:n_plant], ca.vertcat(x_full[n_plant:], ca.DM.zeros(LEGS)))

        x0, _ = initial_state(inner, t, p[: inner.n_parameters], inner_outputs)
        return x0[:n_plant], ca.vertcat(x0[n_plant:], type(p).zeros(LEGS))

    system.initial = InitialRule(start, reads_outputs=True)
    values = np.concatenate([open_loop.values, zoh_observer(spec, study, sample_period_s)])
    return BoundSystem(system, values)
