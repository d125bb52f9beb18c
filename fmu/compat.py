"""A temporary shim: rigid FK as a CasADi expression for *symbolic* (tunable) plant parameters.

``study.kinematics.forward_rigid_expression`` wraps one Newton step in an inner ``ca.Function`` of
eta alone; with a symbolic DerivedPlant (the tunable models FMUs are generated from) that function
has free variables and CasADi refuses to build it.  :func:`tunable_kinematics` swaps in an
equivalent expression-level Newton (same start, same five steps, same angle wrapping) while the
FMU functions are built, and does nothing once the study function handles symbolic plants itself.
"""
from __future__ import annotations

from contextlib import contextmanager

import casadi as ca

from pm3rrr.study import controller as _controller
from pm3rrr.study import kinematics as _kinematics
from pm3rrr.study.plant import symbolic_parameters


def forward_rigid_symbolic(d, theta, guess, iterations: int = 5):
    """eta = FK_rigid(theta): unrolled Newton from ``guess``, valid for symbolic plant parameters."""
    eta_sym = ca.SX.sym("eta", 3)
    theta_of_eta = _kinematics.rigid_motor_angles(d, eta_sym)
    jac_of_eta = ca.jacobian(theta_of_eta, eta_sym)
    eta = guess
    for _ in range(iterations):
        th, jac = ca.substitute([theta_of_eta, jac_of_eta], [eta_sym], [eta])
        residual = th - theta
        eta = eta - ca.solve(jac, ca.atan2(ca.sin(residual), ca.cos(residual)))
    return eta


def _study_function_handles_symbolic() -> bool:
    _, derived = symbolic_parameters()
    try:
        _kinematics.forward_rigid_expression(derived, ca.SX.sym("theta", 3), ca.SX.sym("guess", 3), iterations=1)
    except RuntimeError:
        return False
    return True


@contextmanager
def tunable_kinematics():
    """Build tunable models inside this block (no-op when the study code already supports them)."""
    if _study_function_handles_symbolic():
        yield
        return
    saved = (_kinematics.forward_rigid_expression, _controller.forward_rigid_expression)
    _kinematics.forward_rigid_expression = _controller.forward_rigid_expression = forward_rigid_symbolic
    try:
        yield
    finally:
        _kinematics.forward_rigid_expression, _controller.forward_rigid_expression = saved
