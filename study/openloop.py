"""Open-loop simulation of a mechanical model under a prescribed torque tau(t) [N m].

The state may be extended by the work W = int tau . theta_dot dt [J] so that the
energy balance E(t) - E(0) = W(t) can be checked to solver precision.
"""
from __future__ import annotations

from typing import Callable

import casadi as ca
import numpy as np

from .plant import MechanicalModel
from .solver import Trajectory, integrate

TorqueFn = Callable[[float], np.ndarray]


def _power_functions(model: MechanicalModel) -> tuple[ca.Function, ca.Function]:
    tau = model.terms.tau
    power = ca.dot(tau, model.terms.theta_dot)
    x = model.state
    extra = [model.param_symbols] if model.tunable else []
    return (ca.Function("power", [x, tau, *extra], [power]),
            ca.Function("power_grad", [x, tau, *extra], [ca.jacobian(power, x)]))


def simulate_open_loop(
    model: MechanicalModel,
    torque: TorqueFn,
    x0: np.ndarray,
    t_stop: float,
    *,
    t_eval: np.ndarray | None = None,
    track_work: bool = False,
    method: str = "Radau",
    rtol: float = 1e-9,
    atol: float | np.ndarray = 1e-12,
) -> Trajectory:
    """Integrate the model from ``x0`` [SI] under ``torque(t)`` on [0, t_stop] [s].

    With ``track_work`` the returned states carry one more column: the work done
    by the motors [J].
    """
    n = model.state.shape[0]
    if not track_work:
        return integrate(
            lambda t, x: model.derivative(x, torque(t)),
            lambda t, x: model.jacobian(x, torque(t)),
            x0, t_stop, t_eval=t_eval, method=method, rtol=rtol, atol=atol,
        )
    power, power_grad = _power_functions(model)

    def fun(t, y):
        tau = torque(t)
        return np.append(model.derivative(y[:n], tau), float(power(y[:n], tau, *model._extra_values)))

    def jac(t, y):
        tau = torque(t)
        out = np.zeros((n + 1, n + 1))
        out[:n, :n] = model.jacobian(y[:n], tau)
        out[n, :n] = np.array(power_grad(y[:n], tau, *model._extra_values)).ravel()
        return out

    return integrate(fun, jac, np.append(x0, 0.0), t_stop, t_eval=t_eval, method=method, rtol=rtol,
                     atol=atol if np.isscalar(atol) else np.append(atol, np.min(atol)))
